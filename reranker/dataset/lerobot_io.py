"""PMAP samples in LeRobot's format: one LeRobotDataset (v3.0) per split, one episode per sample.

Layout of ``<out>/<split>/`` (readable offline with ``LeRobotDataset(repo_id, root=<out>/<split>)``):

- frames of an episode = the planned trajectory's waypoints (T frames);
- ``action`` float32 (8,): the waypoint (x, y, z [m] base frame, qx, qy, qz, qw, gripper in [0, 1]);
- ``observation.image`` (``image`` dtype, 224x224x3): frame 0 is the pre-manipulation egocentric image;
  frames 1..T-1 hold a black image (a plan has no later observations; black PNGs cost ~1 kB);
- ``observation.state`` float32 (8,): the robot state when the plan was made (7 joints [rad] +
  gripper), the same in every frame;
- ``label`` int64 (1,): 1 if the executed plan accomplished the instruction, the same in every frame;
- the task string is the instruction;
- ``meta/pmap_episodes.jsonl``: one JSON object per episode (instruction, task family, template,
  label, candidate family, outcome, feasibility report, seed, object list, ...).

LeRobot computes per-episode statistics over every image frame (0.5 s an episode here); the
writer computes the image statistics over frame 0 only (the frames after it are black by
construction), which also makes them the statistics of the pre-manipulation images.
"""

from __future__ import annotations

import json
import shutil
from collections import OrderedDict
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from tqdm import tqdm

from reranker.dataset.card import dataset_card
from reranker.errors import InvalidInputError

IMAGE_KEY = "observation.image"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
LABEL_KEY = "label"
EPISODES_FILE = "meta/pmap_episodes.jsonl"
IMAGE_STATS_CACHE = 256  # frame-0 images whose statistics the fast writer keeps
PNG_COMPRESS_LEVEL = 1  # zlib level of the images' PNG files (2.5 ms a 224 x 224 frame; PIL's default 6: 11.6 ms)


def features(image_size: tuple[int, int] = (224, 224)) -> dict:
    h, w = image_size
    return {
        IMAGE_KEY: {"dtype": "image", "shape": (h, w, 3), "names": ["height", "width", "channels"]},
        STATE_KEY: {"dtype": "float32", "shape": (8,), "names": None},
        ACTION_KEY: {"dtype": "float32", "shape": (8,), "names": ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper"]},
        LABEL_KEY: {"dtype": "int64", "shape": (1,), "names": None},
    }


def single_batch_stats(batch: np.ndarray, quantile_list: list[float] | None = None,
                       num_quantile_bins: int = 5000) -> dict[str, np.ndarray]:
    """What LeRobot's ``RunningQuantileStats`` gives after one ``update(batch)`` (``batch`` (n >= 2, d)), the same
    numbers bit for bit, without its Python loop over every (quantile, dimension) pair, each with its own
    ``cumsum`` of the 5,000-bin histogram (most of a PMAP episode's write time).

    The histogram is integer counts, so counting each value's bin with ``searchsorted`` (``np.histogram``'s rule:
    ``[e_k, e_k+1)``, the last bin closed) gives the same counts; the cumulative sums of integer counts are exact
    in any order; the bin edges, means and interpolation are LeRobot's own expressions. Batches with a non-finite
    value go to LeRobot's class itself."""
    # LeRobot's dataset code is imported where it is used (ARCHITECTURE.md)
    from lerobot.datasets.compute_stats import DEFAULT_QUANTILES, RunningQuantileStats

    quantiles = DEFAULT_QUANTILES if quantile_list is None else quantile_list
    batch = batch.reshape(-1, batch.shape[-1])
    n = batch.shape[0]
    if not np.all(np.isfinite(batch)):
        ref = RunningQuantileStats(quantile_list, num_quantile_bins)
        ref.update(batch)
        return ref.get_statistics()
    batch_mean, batch_mean_sq = np.mean(batch, axis=0), np.mean(batch**2, axis=0)
    lo, hi = np.min(batch, axis=0), np.max(batch, axis=0)
    # RunningQuantileStats.update from count 0: the running means start at the batch's and move by
    # (batch mean - mean) * (n / n), which is kept for its rounding (-0.0 becomes 0.0)
    mean, mean_sq = batch_mean.copy(), batch_mean_sq.copy()
    mean += (batch_mean - mean) * (n / n)
    mean_sq += (batch_mean_sq - mean_sq) * (n / n)
    d, nb = batch.shape[1], num_quantile_bins
    edges = _bin_edges(lo, hi, nb)  # (nb + 1, d)
    # each value's bin (np.histogram's rule: [e_k, e_k+1), the last bin closed)
    bins = np.stack([np.searchsorted(edges[:, i], batch[:, i], side="right") - 1 for i in range(d)], axis=1)
    bins = np.minimum(bins, nb - 1)  # (n, d)
    targets = np.array([q * n for q in quantiles])  # (K,) LeRobot's target counts
    # idx = searchsorted(cumsum, target) (the first bin whose cumulative count reaches the target), before =
    # cumsum[idx - 1], in_bin = cumsum[idx] - before: integer counts, exact whichever way they are counted
    if n <= nb:  # few values: the bin of the ceil(target)-th smallest value, counts by comparison
        ranked = np.sort(bins, axis=0)
        need = np.clip(np.ceil(targets).astype(np.int64), 1, n) - 1
        idx = np.where((targets <= 0)[:, None], 0, np.where((targets > n)[:, None], nb, ranked[need]))  # (K, d)
        before = (ranked[None] < idx[:, None]).sum(axis=1).astype(np.float64)
        in_bin = (ranked[None] <= idx[:, None]).sum(axis=1).astype(np.float64) - before
    else:  # many values (an image's pixels): the histogram's cumulative counts
        counts = np.bincount((bins + nb * np.arange(d)).ravel(), minlength=d * nb).reshape(d, nb)
        cumsum = np.cumsum(np.zeros((d, nb)) + counts, axis=1)
        idx = np.stack([np.searchsorted(cumsum[i], targets) for i in range(d)], axis=1)  # (K, d)
        padded = np.concatenate([np.zeros((d, 1)), cumsum, cumsum[:, -1:]], axis=1)  # cumsum[-1 .. nb]
        before = padded[np.arange(d)[None, :], idx]
        in_bin = padded[np.arange(d)[None, :], idx + 1] - before
    dims = np.arange(d)[None, :]
    inner = np.minimum(idx, nb - 1)
    lower, upper = edges[inner, dims], edges[inner + 1, dims]
    with np.errstate(divide="ignore", invalid="ignore"):
        interpolated = lower + (targets[:, None] - before) / in_bin * (upper - lower)  # LeRobot's expression
    mixed = (idx > 0) & (idx < nb) & (in_bin != 0)  # these interpolate; the others are bin edges
    edge_values = np.where(idx == 0, edges[0][None, :], np.where(idx >= nb, edges[-1][None, :], lower))
    stats = {"min": lo.copy(), "max": hi.copy(), "mean": mean.copy(),
             "std": np.sqrt(np.maximum(0, mean_sq - mean**2)), "count": np.array([n])}
    for k, q in enumerate(quantiles):
        # LeRobot collects numpy scalars: float64 as soon as one interpolates, else the edges' own dtype
        row = np.where(mixed[k], interpolated[k], edge_values[k])
        stats[f"q{int(q * 100):02d}"] = row if mixed[k].any() else row.astype(edges.dtype)
    return stats


def _bin_edges(lo: np.ndarray, hi: np.ndarray, num_bins: int) -> np.ndarray:
    """``np.linspace(lo[i] - 1e-10, hi[i] + 1e-10, num_bins + 1)`` for every i, as columns (num_bins + 1, d): one
    vectorised call (the same arithmetic element by element) unless a step is zero, where ``linspace`` takes
    another path for the whole array."""
    start, stop = lo - 1e-10, hi + 1e-10
    edges = np.linspace(start, stop, num_bins + 1)
    if np.any((stop - start) / num_bins == 0):
        edges = np.stack([np.linspace(start[i], stop[i], num_bins + 1) for i in range(len(lo))], axis=1)
    return edges


def fast_feature_stats(array: np.ndarray, axis, keepdims: bool, quantile_list: list[float] | None = None) -> dict:
    """LeRobot's ``compute_stats.get_feature_stats`` with ``single_batch_stats`` for its one running update."""
    # LeRobot's dataset code is imported where it is used (ARCHITECTURE.md)
    import lerobot.datasets.compute_stats as cs

    reshaped, sample_count = cs._prepare_array_for_stats(array, axis)
    if reshaped.shape[0] < 2:
        return cs._reshape_stats_by_axis(cs._compute_basic_stats(reshaped, sample_count, quantile_list or
                                                                 cs.DEFAULT_QUANTILES), axis, keepdims, array.shape)
    stats = single_batch_stats(reshaped)  # LeRobot's RunningQuantileStats() there: its default quantiles
    stats["count"] = np.array([sample_count])
    return cs._reshape_stats_by_axis(stats, axis, keepdims, array.shape)


@contextmanager
def _frame0_image_stats(memo: dict | None = None):
    """LeRobot's episode statistics with images reduced to frame 0 (the PMAP format: the later frames are
    black). With ``memo`` (frame-0 image path -> its statistics), an image shared by several episodes (the
    candidates of one scene) is reduced once: the statistics of an image depend on its pixels only."""
    # LeRobot's dataset code is imported where it is used (ARCHITECTURE.md)
    import lerobot.datasets.lerobot_dataset as lrd

    original = lrd.compute_episode_stats

    def stats(episode_data, feats, quantile_list=None):
        images = [k for k in episode_data if feats.get(k, {}).get("dtype") in ("image", "video")]
        slim = {k: (v[:1] if k in images else v) for k, v in episode_data.items()}
        if memo is None:
            return original(slim, feats, quantile_list)
        key = tuple(str(slim[k][0]) for k in images)
        cached = memo.get(key)
        if cached is None:
            out = original(slim, feats, quantile_list)
            memo[key] = {k: out[k] for k in images}
            if len(memo) > IMAGE_STATS_CACHE:
                memo.pop(next(iter(memo)))
            return out
        rest = original({k: v for k, v in slim.items() if k not in images}, feats, quantile_list)
        return {k: ({s: np.copy(v) for s, v in cached[k].items()} if k in images else rest[k])
                for k in episode_data if k in images or k in rest}  # LeRobot's key order

    lrd.compute_episode_stats = stats
    try:
        yield
    finally:
        lrd.compute_episode_stats = original


class _EpisodeTable:
    """What LeRobot's ``_save_episode_data`` uses of its per-episode ``datasets.Dataset``: the length and
    ``with_format("arrow")[:]``, here an Arrow table built directly from the episode buffer."""

    def __init__(self, table):
        self.table = table

    def __len__(self) -> int:
        return self.table.num_rows

    def with_format(self, *args, **kwargs) -> _EpisodeTable:
        return self

    def __getitem__(self, key):
        return self.table


class _ArrowEpisodes:
    """Stands in for the ``datasets`` module inside ``lerobot.datasets.lerobot_dataset`` while PMAP episodes
    are saved: ``Dataset.from_dict(buffer, features)`` becomes the Arrow table that ``datasets`` would build
    and ``embed_images`` would embed (same schema, same values, images as PNG bytes + file name: tested
    equal), without ``datasets``' per-frame encoding, which is most of the write time. Every other
    attribute is the real module's."""

    def __init__(self, real, cache_size: int = 64):
        self._real, self._png, self._cache_size = real, OrderedDict(), cache_size
        self.Dataset = SimpleNamespace(from_dict=self._from_dict)

    def __getattr__(self, name):
        return getattr(self._real, name)

    def _bytes(self, path: str) -> bytes:
        """The file's bytes, from a least-recently-used cache (the blank frame is used by every episode)."""
        b = self._png.get(path)
        if b is None:
            b = self._png[path] = Path(path).read_bytes()
            if len(self._png) > self._cache_size:
                self._png.popitem(last=False)
        self._png.move_to_end(path)
        return b

    def _from_dict(self, mapping: dict, features=None, split=None) -> _EpisodeTable:
        # datasets (and its pyarrow) are imported where they are used (ARCHITECTURE.md)
        import datasets
        import pyarrow as pa

        schema = features.arrow_schema
        columns = []
        for name in schema.names:
            ft, typ, v = features[name], schema.field(name).type, mapping[name]
            if isinstance(ft, datasets.Image):
                paths = [str(p) for p in v]
                columns.append(pa.StructArray.from_arrays(
                    [pa.array([self._bytes(p) for p in paths], pa.binary()),
                     pa.array([Path(p).name for p in paths], pa.string())], fields=list(typ)))
            elif pa.types.is_fixed_size_list(typ):
                flat = np.asarray(np.stack(v), dtype=typ.value_type.to_pandas_dtype()).reshape(-1)
                columns.append(pa.FixedSizeListArray.from_arrays(pa.array(flat), type=typ))
            else:
                columns.append(pa.array(np.asarray(v).reshape(len(v), -1)[:, 0].astype(typ.to_pandas_dtype())))
        return _EpisodeTable(pa.Table.from_arrays(columns, schema=schema))


@contextmanager
def _fast_episode_save(writer: PMAPWriter | None = None):
    """Patch LeRobot's episode save for PMAP episodes: image statistics over frame 0 (the format); with a
    ``writer`` also the fast path: the episode table built directly in Arrow (``_ArrowEpisodes``), task
    indices looked up once per episode instead of once per frame, a scene image's statistics computed once,
    LeRobot's per-feature statistics by ``fast_feature_stats`` (bit for bit the same), and ``meta/info.json``,
    ``meta/stats.json`` and ``meta/tasks.parquet`` written when the writer closes instead of after every episode.
    ``None``: LeRobot's own path (the reference the fast path is tested against)."""
    # LeRobot's dataset code is imported where it is used (ARCHITECTURE.md)
    import lerobot.datasets.lerobot_dataset as lrd

    if writer is None:
        with _frame0_image_stats():
            yield
        return
    import lerobot.datasets.compute_stats as cs

    originals = (lrd.embed_images, lrd.datasets, lrd.LeRobotDatasetMetadata.get_task_index, lrd.write_info,
                 lrd.write_stats, lrd.write_tasks)
    original_feature_stats = cs.get_feature_stats
    original_task_index = originals[2]

    def task_index(meta, task):
        cache = meta.__dict__.setdefault("_pmap_task_index", {})
        if task not in cache:
            i = original_task_index(meta, task)
            if i is None:
                return None
            cache[task] = i
        return cache[task]

    lrd.embed_images = lambda dataset: dataset  # the table already holds the image bytes
    lrd.datasets = writer._arrow
    lrd.LeRobotDatasetMetadata.get_task_index = task_index
    # PMAPWriter.close writes these once (LeRobot rewrites meta/tasks.parquet whenever an episode brings a new task)
    lrd.write_info = lrd.write_stats = lrd.write_tasks = lambda *args, **kwargs: None
    cs.get_feature_stats = fast_feature_stats  # the same numbers (single_batch_stats)
    try:
        with _frame0_image_stats(writer._image_stats):
            yield
    finally:
        cs.get_feature_stats = original_feature_stats
        (lrd.embed_images, lrd.datasets, lrd.LeRobotDatasetMetadata.get_task_index, lrd.write_info,
         lrd.write_stats, lrd.write_tasks) = originals


def scratch_dir(root: Path) -> Path:
    """Where a writer of ``root`` keeps its PNG files until they are embedded: ``.<name>.png-tmp`` beside
    ``root``, inside the output folder (not the system's temp folder), so that a killed run leaves nothing
    outside it and the next run over the same folder clears it."""
    return root.parent / f".{root.name}.png-tmp"


class PMAPWriter:
    """Write PMAP episodes to a new LeRobotDataset at ``root`` (which must not exist)."""

    def __init__(self, root: str | Path, repo_id: str, *, fps: int = 10, image_size: tuple[int, int] = (224, 224),
                 fast: bool = True):
        # LeRobot, datasets and PIL are imported where they are used (ARCHITECTURE.md)
        import datasets
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self.fast = fast  # False: LeRobot's own episode save (the reference the fast path is tested against)
        self._arrow, self._image_stats = _ArrowEpisodes(datasets), {}
        self.root = Path(root)
        if self.root.exists():
            raise InvalidInputError(f"{self.root} exists; LeRobotDataset.create needs a new directory")
        self.image_size = tuple(image_size)
        self.ds = LeRobotDataset.create(repo_id=repo_id, fps=fps, features=features(image_size), root=self.root,
                                        use_videos=False, image_writer_threads=0)
        self._tmp = scratch_dir(self.root)
        if self._tmp.exists():  # left by a killed run
            shutil.rmtree(self._tmp)
        self._tmp.mkdir(parents=True)
        from PIL import Image

        self._blank = self._tmp / "blank.png"
        Image.fromarray(np.zeros((*self.image_size, 3), np.uint8)).save(self._blank)
        self._images: dict[int, Path] = {}
        self.meta: list[dict] = []

    def image_path(self, image: np.ndarray, image_id=None) -> Path:
        """A PNG of ``image``, written once per ``image_id`` (e.g. the scene index; None: always a new file)."""
        # PIL is imported where it is used
        from PIL import Image

        key = ("new", len(self._images)) if image_id is None else image_id
        if key not in self._images:
            if image.shape != (*self.image_size, 3) or image.dtype != np.uint8:
                raise InvalidInputError(f"image must be uint8 {(*self.image_size, 3)}; got {image.dtype} {image.shape}")
            p = self._tmp / f"img{len(self._images):07d}.png"
            # zlib level 1: the same pixels (PNG is lossless) in a quarter of the default level's time, ~23% larger
            Image.fromarray(image).save(p, compress_level=PNG_COMPRESS_LEVEL)
            self._images[key] = p
        return self._images[key]

    def add(self, image: np.ndarray, state: np.ndarray, trajectory: np.ndarray, label: int, instruction: str,
            meta: dict, image_id=None) -> None:
        T = len(trajectory)
        buf = self.ds.create_episode_buffer()
        buf["size"] = T
        buf["task"] = [instruction] * T
        buf["frame_index"] = list(range(T))
        buf["timestamp"] = [k / self.ds.fps for k in range(T)]
        buf[IMAGE_KEY] = [str(self.image_path(image, image_id))] + [str(self._blank)] * (T - 1)
        buf[STATE_KEY] = [np.asarray(state, np.float32)] * T
        buf[ACTION_KEY] = list(np.asarray(trajectory, np.float32))
        buf[LABEL_KEY] = [np.array([int(label)], np.int64)] * T
        # datasets is imported where it is used (ARCHITECTURE.md)
        import datasets

        datasets.disable_progress_bars()  # one "Map" bar per episode otherwise
        try:
            with _fast_episode_save(self if self.fast else None):
                self.ds.save_episode(episode_data=buf)
        finally:
            datasets.enable_progress_bars()
        self.meta.append({"episode_index": len(self.meta), **meta})

    def close(self, card: str | None = None) -> None:
        # LeRobot's dataset code is imported where it is used (ARCHITECTURE.md)
        from lerobot.datasets.utils import write_info, write_stats, write_tasks

        self.ds.finalize()
        if self.fast:  # deferred by the fast episode save
            if self.ds.meta.tasks is not None:
                write_tasks(self.ds.meta.tasks, self.root)
            write_info(self.ds.meta.info, self.root)
            if self.ds.meta.stats is not None:
                write_stats(self.ds.meta.stats, self.root)
        with (self.root / EPISODES_FILE).open("w") as f:
            for m in self.meta:
                f.write(json.dumps(m, default=_json_default) + "\n")
        if card is not None:
            (self.root / "README.md").write_text(card)
        shutil.rmtree(self._tmp, ignore_errors=True)


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"{type(v).__name__} is not JSON serialisable")


def episode_meta(rec, k: int, j: int | str | None = None) -> dict:
    """The metadata line of sample ``(rec, k, j)``: candidate ``k`` of scene ``rec`` under the scene's own
    instruction (``j`` None), the same in the scene's image twin (``j`` ``"twin"``: ``twin`` true, the
    twin's objects and the names of the two that traded places in ``swap``), or under its hindsight
    relabel ``j`` (``hindsight`` true, the scene's own instruction kept as ``original_instruction``)."""
    # the worker brings MuJoCo: reading a dataset (reranker.dataset.pmap) needs none
    from reranker.dataset.worker import TWIN

    c = rec.candidates[k]
    task = {"instruction": rec.instruction, "task_family": rec.task_family, "template_id": rec.template_id,
            "template_group": rec.template_group, "target": rec.target, "reference": rec.reference,
            "direction": rec.direction, "label": c.label, "failure_reason": c.failure_reason}
    twin = j == TWIN
    if twin:
        task.update(label=rec.twin.labels[k], failure_reason=rec.twin.failure_reasons[k])
    elif j is not None:
        task = dict(c.hindsight[j])
    return {
        "instruction": task["instruction"], "task_family": task["task_family"], "template_id": task["template_id"],
        "template_group": task["template_group"], "label": task["label"], "candidate_family": c.family,
        "candidate_info": c.info, "success": bool(task["label"]), "failure_reason": task["failure_reason"],
        "exec_status": c.exec_status, "duration_s": c.duration_s, "max_tracking_error_ee_m": c.max_tracking_error_ee_m,
        "feasible": c.feasible, "feasibility_reasons": c.feasibility_reasons,
        "first_failing_waypoint": c.first_failing_waypoint, "margins": c.margins,
        "scene_index": rec.index, "scene_seed": rec.seed, "candidate_index": k, "split": rec.split,
        "target": task["target"], "reference": task["reference"], "direction": task["direction"],
        "objects": rec.twin.objects if twin else rec.objects, "hindsight": j is not None and not twin,
        "twin": twin, "swap": list(rec.twin.swap) if twin else None, "original_instruction": rec.instruction,
    }


class SplitWriters:
    """One ``PMAPWriter`` per split under ``<out>/<split>``, fed sample by sample (``add``), so a generation
    run can write while its workers simulate; ``close`` writes the dataset cards. A split directory left by
    an interrupted run is replaced. ``code``: the version of the code and libraries the samples were made with
    (``generate.code_version``), named in the cards."""

    def __init__(self, config, out: str | Path, *, progress: bool = True, code: dict | None = None):
        self.config, self.out, self.progress, self.code = config, Path(out), progress, code
        self.writers: dict[str, PMAPWriter] = {}
        self.bar = None

    def add(self, split: str, rec, k: int, j: int | None) -> None:
        w = self.writers.get(split)
        if w is None:
            root = self.out / split
            if root.exists():
                shutil.rmtree(root)  # a half-written split from an interrupted run
            w = self.writers[split] = PMAPWriter(root, f"{self.config.repo_id_prefix}-{split}", fps=self.config.fps)
        meta = episode_meta(rec, k, j)
        image, image_id = (rec.twin.image, f"{rec.index}-twin") if meta["twin"] else (rec.image, rec.index)
        w.add(image, rec.q_start, rec.candidates[k].trajectory, meta["label"], meta["instruction"], meta,
              image_id=image_id)
        if self.progress:
            if self.bar is None:
                self.bar = tqdm(total=sum(self.config.sizes.values()), desc="written", unit="ep")
            self.bar.update(1)

    def close(self) -> dict[str, Path]:
        roots = {}
        for split in self.config.splits:
            w = self.writers.get(split)
            if w is None:
                continue
            w.close(dataset_card(self.config, split, w.meta, self.code))
            roots[split] = w.root
        if self.bar is not None:
            self.bar.close()
        (self.out / "README.md").write_text(dataset_card(self.config, None,
                                                         [m for s in roots for m in _read_meta(roots[s])], self.code))
        return roots


def write_splits(config, samples: dict[str, list], out: str | Path, *, progress: bool = True) -> dict[str, Path]:
    """Write each split's selected ``(SceneRecord, candidate index, hindsight index)`` samples to ``<out>/<split>``."""
    writers = SplitWriters(config, out, progress=progress)
    for split, triples in samples.items():
        for rec, k, j in triples:
            writers.add(split, rec, k, j)
    return writers.close()


def _read_meta(root: Path) -> list[dict]:
    p = Path(root) / EPISODES_FILE
    if not p.is_file():
        raise InvalidInputError(f"{root} is not a PMAP LeRobotDataset: {EPISODES_FILE} is missing")
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]


read_episode_meta = _read_meta
