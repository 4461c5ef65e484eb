"""Generate a simulated PMAP dataset: schedule scenes on workers, cache each scene, select, write.

1. Scenes are numbered 0, 1, 2, ...; scene ``i``'s split, env seed and generators derive from
   ``(base_seed, i)`` only (``worker.scene_split``, ``worker.scene_seed``), so a scene's record does not
   depend on which worker ran it or when.
2. Rounds of ``batch_scenes`` scenes whose split still needs samples run on the backend (``serial``:
   this process; ``local``: a process pool of ``workers``; ``ray``: Ray tasks on a cluster, one
   ``SceneWorker`` per Ray worker process). Every finished scene is written to
   ``<out>/.work/scenes/<i>.pkl`` at once, so an interrupted run resumes with the scenes it has.
3. ``select`` walks scenes in index order and takes candidates while their split's label-1 /
   label-0 quota has room: the result depends on the records only, hence resumed, parallel and
   serial runs with the same config give the same dataset.
4. ``SplitWriters`` (``lerobot_io``) writes one LeRobotDataset per split. Selected samples are final, so
   they are written while the next round simulates (the writer runs in this process between the
   workers' results): writing costs no extra wall time when the cores are busy with simulation anyway.
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import numpy as np
from tqdm import tqdm

from reranker.dataset.config import DatasetConfig
from reranker.dataset.worker import REJECTED, TWIN, SceneRecord, SceneWorker, scene_split

MAX_SCENES = 10_000_000


class SceneCache:
    """One pickle per finished scene under ``<root>/scenes``; writes are atomic (tmp file + rename)."""

    def __init__(self, root: Path):
        self.dir = Path(root) / "scenes"
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, index: int) -> Path:
        return self.dir / f"{index:07d}.pkl"

    def has(self, index: int) -> bool:
        return self.path(index).is_file()

    def load(self, index: int) -> SceneRecord:
        with self.path(index).open("rb") as f:
            return pickle.load(f)

    def save(self, rec: SceneRecord) -> None:
        tmp = self.path(rec.index).with_suffix(f".tmp{os.getpid()}")
        with tmp.open("wb") as f:
            pickle.dump(rec, f, protocol=pickle.HIGHEST_PROTOCOL)
        tmp.replace(self.path(rec.index))


# --- backends: map scene indices to records -----------------------------------------------------------

_WORKER: SceneWorker | None = None  # one per pool process (set by the initializer)


def _init_pool(config: DatasetConfig) -> None:
    global _WORKER
    _WORKER = SceneWorker(config)


def _run_in_pool(index: int) -> SceneRecord:
    return _WORKER.run(index)


def run_scenes(config: DatasetConfig, indices: list[int], on_done: Callable[[SceneRecord], None],
               *, pool=None, serial_worker: SceneWorker | None = None) -> None:
    """Run ``indices`` on the configured backend, calling ``on_done`` for each record as it finishes."""
    if config.backend == "serial":
        for i in indices:
            on_done(serial_worker.run(i))
    elif config.backend == "local":
        for rec in pool.imap_unordered(_run_in_pool, indices):
            on_done(rec)
    else:
        import ray

        pending = [pool(i) for i in indices]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            on_done(ray.get(done[0]))


class _Backend:
    """Context manager holding the process pool or the Ray remote function."""

    def __init__(self, config: DatasetConfig):
        self.config = config
        self.pool = self.serial = None
        self._ray_started = False

    def __enter__(self):
        cfg = self.config
        if cfg.backend == "serial":
            self.serial = SceneWorker(cfg)
        elif cfg.backend == "local":
            import multiprocessing as mp

            self.pool = mp.get_context("spawn").Pool(cfg.workers, initializer=_init_pool, initargs=(cfg,))
        else:
            import ray

            if not ray.is_initialized():
                ray.init(address=cfg.ray_address, num_cpus=None if cfg.ray_address else cfg.workers,
                         include_dashboard=False, log_to_driver=False)
                self._ray_started = True
            self.pool = _ray_task(cfg)
        return self

    def __exit__(self, *exc):
        if self.pool is not None and self.config.backend == "local":
            self.pool.terminate()
            self.pool.join()
        if self._ray_started:
            import ray

            ray.shutdown()


def _run_scene_ray(index: int, config: DatasetConfig) -> SceneRecord:
    """Body of the Ray task: one ``SceneWorker`` per Ray worker process, reused by its later tasks."""
    global _WORKER
    if _WORKER is None or _WORKER.config != config:
        _WORKER = SceneWorker(config)
    return _WORKER.run(index)


def _ray_task(config: DatasetConfig):
    import ray

    ref = ray.put(config)
    remote = ray.remote(num_cpus=1)(_run_scene_ray)
    return lambda index: remote.remote(index, ref)


# --- selection ------------------------------------------------------------------------------------------


class Selector:
    """Takes samples in scene order while the split's (label-1, label-0) quotas have room.

    A sample is ``(record, candidate index, j)``; ``j`` is ``None`` for the instruction the scene was drawn
    with, ``TWIN`` for the same instruction in the scene's image twin (``record.twin``), else an index into
    ``candidates[k].hindsight`` (see ``hindsight_order``).
    """

    def __init__(self, config: DatasetConfig):
        self.config = config
        self.want = {s: list(config.quotas(s)) for s in config.splits}
        self.samples: dict[str, list[tuple[SceneRecord, int, int | None]]] = {s: [] for s in config.splits}

    def needs(self, split: str) -> bool:
        pos, neg = self.want[split]
        return pos > 0 or neg > 0

    @property
    def done(self) -> bool:
        return not any(self.needs(s) for s in self.want)

    def _offer(self, split: str, rec: SceneRecord, k: int, j: int | None, label: int) -> None:
        want = self.want[split]
        if want[1] < 0:  # unbalanced: take everything up to the size
            if want[0] > 0:
                self.samples[split].append((rec, k, j))
                want[0] -= 1
            if want[0] == 0:
                want[1] = 0
            return
        slot = 0 if label == 1 else 1
        if want[slot] > 0:
            self.samples[split].append((rec, k, j))
            want[slot] -= 1

    def add(self, rec: SceneRecord) -> None:
        if rec.status == REJECTED or not self.needs(rec.split):
            return
        for k, c in enumerate(rec.candidates):
            self._offer(rec.split, rec, k, None, c.label)
            if rec.twin is not None:
                self._offer(rec.split, rec, k, TWIN, rec.twin.labels[k])
            for j in hindsight_order(self.config, rec, k):
                self._offer(rec.split, rec, k, j, c.hindsight[j]["label"])


def hindsight_order(config: DatasetConfig, rec: SceneRecord, k: int) -> list[int]:
    """The hindsight relabels of candidate ``k`` that are offered as samples, in order: up to
    ``hindsight_positives`` achieved and ``hindsight_negatives`` missed instructions, those of the scene's
    own task family first (the hard cases: same verb, another object or place), otherwise in an order
    drawn from ``(base_seed, scene index, 4, k)``."""
    hs = rec.candidates[k].hindsight
    if not hs:
        return []
    perm = np.random.default_rng([config.base_seed, rec.index, 4, k]).permutation(len(hs))
    perm = sorted(perm.tolist(), key=lambda j: hs[j]["task_family"] != rec.task_family)  # stable
    pos = [j for j in perm if hs[j]["label"] == 1][: config.hindsight_positives]
    neg = [j for j in perm if hs[j]["label"] == 0][: config.hindsight_negatives]
    return sorted(pos + neg, key=perm.index)


SAMPLES_PER_SCENE = 4  # a generous guess of the samples one scene adds while its split needs both classes


def round_size(config: DatasetConfig, selector: Selector) -> int:
    """Scenes in the next round: ``batch_scenes``, fewer near the end, so that the last rounds do not simulate
    a full batch for a handful of missing samples (at least two per worker, to keep the workers busy).
    The dataset does not depend on it (``select`` walks scenes in index order)."""
    remaining = sum(max(n, 0) for s in selector.want for n in selector.want[s])
    return int(np.clip(np.ceil(remaining / SAMPLES_PER_SCENE), min(2 * config.workers, config.batch_scenes),
                       config.batch_scenes))


def iter_needed(config: DatasetConfig, selector: Selector, start: int) -> Iterator[int]:
    for i in range(start, MAX_SCENES):
        if selector.needs(scene_split(config, i)):
            yield i


def generate(config: DatasetConfig, out: str | Path, *, progress: bool = True, write: bool = True,
             max_scenes: int | None = None) -> dict:
    """Generate (or resume) the dataset of ``config`` under ``out``; returns a summary dict.

    ``max_scenes`` stops after that many newly simulated scenes (used to test resuming).
    """
    out = Path(out)
    cache = SceneCache(out / ".work")
    sel = Selector(config)
    total = sum(config.sizes.values())
    bar = tqdm(total=total, desc="generate-dataset", disable=not progress, unit="sample")
    done: dict[int, SceneRecord] = {}
    cursor = 0
    simulated = 0
    writers, pending = None, []  # samples selected but not written yet: (split, rec, k, j)
    if write:
        from reranker.dataset.lerobot_io import SplitWriters

        writers = SplitWriters(config, out, progress=False)

    def drain() -> None:
        for sample in pending:
            writers.add(*sample)
        pending.clear()

    from reranker.progress import quiet_library_bars

    with quiet_library_bars(), _Backend(config) as be:  # one bar (samples): LeRobot's per-episode bars are silenced
        while not sel.done:
            batch = []
            for i in _take(iter_needed(config, sel, cursor), round_size(config, sel)):
                batch.append(i)
            todo = [i for i in batch if not cache.has(i)]
            stop = max_scenes is not None and len(todo) > max_scenes - simulated
            if stop:
                todo = todo[: max(0, max_scenes - simulated)]

            def on_done(rec: SceneRecord) -> None:
                cache.save(rec)
                done[rec.index] = rec
                if writers is not None:  # write the previous round's samples while the workers simulate
                    drain()

            run_scenes(config, todo, on_done, pool=be.pool, serial_worker=be.serial)
            simulated += len(todo)
            if stop:  # interrupted on purpose: the finished scenes are cached, a later call resumes
                bar.close()
                return {"complete": False, "simulated": simulated}
            before = {s: len(v) for s, v in sel.samples.items()}
            for i in batch:  # in index order, whatever order they finished in
                sel.add(done.pop(i) if i in done else cache.load(i))
                if sel.done:
                    break
            pending.extend((s, *t) for s in sel.samples for t in sel.samples[s][before[s]:])
            bar.update(sum(len(v) for v in sel.samples.values()) - sum(before.values()))
            cursor = batch[-1] + 1
    bar.close()
    summary = {"complete": True, "simulated": simulated, "scenes_used": cursor,
               "samples": {s: len(v) for s, v in sel.samples.items()}}
    if writers is not None:
        drain()
        writers.close()
    summary["selector"] = sel
    return summary


def _take(it: Iterable[int], n: int) -> list[int]:
    out = []
    for i in it:
        out.append(i)
        if len(out) == n:
            break
    return out
