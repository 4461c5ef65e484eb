"""Generate a simulated PMAP dataset: schedule scenes on workers, cache each scene, select, write.

1. Scenes are numbered 0, 1, 2, ...; scene ``i``'s split, env seed and generators derive from
   ``(base_seed, i)`` only (``worker.scene_split``, ``worker.scene_seed``), so a scene's record does not
   depend on which worker ran it or when.
2. Rounds of ``batch_scenes`` scenes whose split still needs samples run on the backend (``serial``:
   this process; ``local``: a process pool of ``workers``; ``ray``: Ray tasks on a cluster, one
   ``SceneWorker`` per Ray worker process). Every finished scene is written to
   ``<out>/.work/scenes/<i>.npz`` at once (arrays and JSON, read without pickle: a planted cache file cannot
   run code), so an interrupted run resumes with the scenes it has. ``<out>/.work/run.json`` records the
   configuration and the code version (``work_record``) the scenes were made with; a resume with another
   one is refused with the difference (``ResumeError``), so a folder never mixes two runs.
3. ``select`` walks scenes in index order and takes candidates while their split's label-1 /
   label-0 quota has room: the result depends on the records only, hence resumed, parallel and
   serial runs with the same config give the same dataset.
4. ``SplitWriters`` (``lerobot_io``) writes one LeRobotDataset per split. Selected samples are final, so
   they are written while the next round simulates (the writer runs in this process between the
   workers' results): writing costs no extra wall time when the cores are busy with simulation anyway.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import json
import multiprocessing as mp
import os
import zipfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import fields
from pathlib import Path

import numpy as np
from tqdm import tqdm

from reranker import __version__
from reranker.dataset.config import DatasetConfig
from reranker.dataset.lerobot_io import SplitWriters
from reranker.dataset.worker import (
    REJECTED,
    TWIN,
    CandidateRecord,
    SceneRecord,
    SceneWorker,
    TwinRecord,
    scene_split,
)
from reranker.errors import ResumeError
from reranker.progress import quiet_library_bars
from reranker.robots import _CONFIG_DIR

MAX_SCENES = 10_000_000
WORK_FORMAT = "pmap-sim-work/1"
RUN_FILE = "run.json"
# DatasetConfig fields that decide how, not what, is simulated (the dataset does not depend on them)
EXECUTION_KEYS = ("backend", "workers", "batch_scenes", "ray_address")
# the code a scene record depends on: its modules (fingerprinted) and the libraries' versions
GENERATION_MODULES = ("envs", "policies", "reranker.dataset", "reranker.feasibility", "reranker.executor",
                      "reranker.ik", "reranker.ik_kernel", "reranker.kinematics", "reranker.timing",
                      "reranker.trajectory", "reranker.robots", "reranker.assets", "reranker.inputs")
GENERATION_LIBRARIES = ("mujoco", "pin", "coal", "ruckig", "numpy", "scipy", "gymnasium", "example-robot-data")
_ARRAYS = ("image", "q_start")


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"{type(v).__name__} is not JSON serialisable")


class SceneCache:
    """One ``.npz`` per finished scene under ``<root>/scenes``: the image, the start state and every
    candidate's trajectory as arrays, everything else as JSON text (the ``meta`` entry). Read with
    ``allow_pickle=False`` (nothing in the cache can run code); writes are atomic (tmp file + rename)."""

    def __init__(self, root: Path):
        self.dir = Path(root) / "scenes"
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, index: int) -> Path:
        return self.dir / f"{index:07d}.npz"

    def has(self, index: int) -> bool:
        return self.path(index).is_file()

    def load(self, index: int) -> SceneRecord:
        f = self.path(index)
        try:
            with np.load(f, allow_pickle=False) as z:
                meta = json.loads(z["meta"].tobytes().decode("utf-8"))
                arrays = {k: z[k] for k in _ARRAYS if k in z.files}
                trajs = [z[f"trajectory_{k}"] for k in range(len(meta["candidates"]))]
                twin = meta.pop("twin")
                if twin is not None:
                    twin = TwinRecord(**{**twin, "swap": tuple(twin["swap"]), "image": z["twin_image"]})
            cands = [CandidateRecord(trajectory=t, **c) for t, c in zip(trajs, meta.pop("candidates"), strict=True)]
            return SceneRecord(**meta, **arrays, candidates=cands, twin=twin)
        except (OSError, ValueError, KeyError, TypeError, RecursionError, zipfile.BadZipFile) as e:
            raise ResumeError(f"the cached scene {f} is unreadable or not a scene record ({type(e).__name__}: {e}); "
                              "delete it to have that scene simulated again") from None

    def save(self, rec: SceneRecord) -> None:
        arrays = {k: getattr(rec, k) for k in _ARRAYS if getattr(rec, k) is not None}
        cands = []
        for k, c in enumerate(rec.candidates):
            arrays[f"trajectory_{k}"] = c.trajectory
            cands.append({f.name: getattr(c, f.name) for f in fields(c) if f.name != "trajectory"})
        meta = {f.name: getattr(rec, f.name) for f in fields(rec) if f.name not in (*_ARRAYS, "candidates", "twin")}
        meta["candidates"] = cands
        meta["twin"] = None
        if rec.twin is not None:  # the image twin: its image as an array, the rest as JSON
            arrays["twin_image"] = rec.twin.image
            meta["twin"] = {f.name: getattr(rec.twin, f.name) for f in fields(rec.twin) if f.name != "image"}
        arrays["meta"] = np.frombuffer(json.dumps(meta, default=_json_default).encode("utf-8"), dtype=np.uint8)
        tmp = self.dir / f".{rec.index:07d}.{os.getpid()}.tmp"
        with tmp.open("wb") as fh:
            np.savez(fh, **arrays)
        tmp.replace(self.path(rec.index))


def code_version() -> dict:
    """The version of everything a scene record depends on: a fingerprint of ``GENERATION_MODULES``' source
    files (and the robot configs) and the versions of ``GENERATION_LIBRARIES``."""
    files = []
    for name in GENERATION_MODULES:
        mod = importlib.import_module(name)
        f = Path(mod.__file__)
        files += sorted(f.parent.rglob("*.py")) if f.name == "__init__.py" else [f]
    files += sorted(_CONFIG_DIR.glob("*.yaml"))
    h = hashlib.sha256()
    for f in files:
        h.update(f"{f.parent.name}/{f.name}\0".encode() + f.read_bytes() + b"\0")
    libs = {}
    for lib in GENERATION_LIBRARIES:
        try:
            libs[lib] = importlib.metadata.version(lib)
        except importlib.metadata.PackageNotFoundError:
            libs[lib] = "not installed"
    return {"reranker": __version__, "source_sha256": h.hexdigest()[:16], "libraries": libs}


def work_record(config: DatasetConfig) -> dict:
    """What ``<out>/.work/run.json`` records: the config (without ``EXECUTION_KEYS``) and ``code_version``."""
    cfg = {k: v for k, v in config.to_dict().items() if k not in EXECUTION_KEYS}
    return json.loads(json.dumps({"format": WORK_FORMAT, "config": cfg, "code": code_version()}))


def claim_work_folder(work: Path, config: DatasetConfig) -> None:
    """Start ``work`` for ``config``, or check that a partial run there was made with the same config and
    code; raises ``ResumeError`` with the differences otherwise."""
    claim_work(work, work_record(config))


def claim_work(work: Path, record: dict) -> None:
    """``claim_work_folder`` for any JSON ``record`` of what the cached scenes depend on (its config and code)."""
    f = work / RUN_FILE
    scenes = work / "scenes"
    if not f.is_file():
        if scenes.is_dir() and any(scenes.iterdir()):
            raise ResumeError(f"{work} holds cached scenes but no {RUN_FILE} (an older or foreign run): they cannot be "
                              f"told apart from this run's; delete {work} (or choose another --out) to start over")
        work.mkdir(parents=True, exist_ok=True)
        f.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
        return
    try:
        old = json.loads(f.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError, RecursionError) as e:
        raise ResumeError(f"{f} is unreadable ({e}); delete {work} to start over") from None
    diff = _diff(old, record)
    if diff:
        raise ResumeError(f"{work} holds a partial run made with another configuration or code: "
                          + "; ".join(diff[:8]) + (f" (+{len(diff) - 8} more)" if len(diff) > 8 else "")
                          + f". Resume with the same config and code, or delete {work} (or choose another --out)")


def _diff(a, b, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in _diff(a.get(k), b.get(k), f"{prefix}.{k}".lstrip("."))]
    return [] if a == b else [f"{prefix}: then {a!r}, now {b!r}"]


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
        # Ray is imported where it is used (ARCHITECTURE.md): importing this module loads no Ray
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
            self.pool = mp.get_context("spawn").Pool(cfg.workers, initializer=_init_pool, initargs=(cfg,))
        else:
            # Ray is imported where it is used (ARCHITECTURE.md): importing this module loads no Ray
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
            # Ray is imported where it is used (ARCHITECTURE.md): importing this module loads no Ray
            import ray

            ray.shutdown()


def _run_scene_ray(index: int, config: DatasetConfig) -> SceneRecord:
    """Body of the Ray task: one ``SceneWorker`` per Ray worker process, reused by its later tasks."""
    global _WORKER
    if _WORKER is None or _WORKER.config != config:
        _WORKER = SceneWorker(config)
    return _WORKER.run(index)


def _ray_task(config: DatasetConfig):
    # Ray is imported where it is used (ARCHITECTURE.md): importing this module loads no Ray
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
    claim_work_folder(out / ".work", config)
    cache = SceneCache(out / ".work")
    sel = Selector(config)
    total = sum(config.sizes.values())
    bar = tqdm(total=total, desc="generate-dataset", disable=not progress, unit="sample")
    done: dict[int, SceneRecord] = {}
    cursor = 0
    simulated = 0
    writers, pending = None, []  # samples selected but not written yet: (split, rec, k, j)
    if write:
        writers = SplitWriters(config, out, progress=False, code=code_version())

    def drain() -> None:
        for sample in pending:
            writers.add(*sample)
        pending.clear()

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
