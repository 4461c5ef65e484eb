"""Read a PMAP LeRobotDataset for training: ``PMAPLeRobotDataset(root)[i]`` is the scorer's ``Sample``.

Each item (``reranker.scorer.data.Sample``): ``image`` uint8 (H, W, 3), the pre-manipulation image
(frame 0); ``instruction`` str (the task string); ``trajectory`` float32 (T, 8), the episode's
``action`` frames; ``label`` int; ``metadata`` dict[str, str] (task_family, template_id,
candidate_family, failure_reason, scene_seed, split, ... from ``meta/pmap_episodes.jsonl``).

``load_split`` is the scorer's data-source factory: set ``data.source:
reranker.dataset.pmap:load_split`` and ``data.options: {root: <dataset dir>}`` in a scorer config; ``extra_train:
[<dir>, ...]`` adds more training samples (e.g. ``reranker generate-proposals``' base-policy proposals), each a
folder holding a ``train`` split, concatenated after the dataset's own (``ConcatPMAP``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from envs.tabletop.catalogue import get_object
from reranker.dataset.lerobot_io import ACTION_KEY, IMAGE_KEY, read_episode_meta
from reranker.errors import InvalidInputError, UnknownNameError
from reranker.scorer.data import Sample, resize_image

META_FIELDS = ("task_family", "template_id", "template_group", "candidate_family", "failure_reason",
               "exec_status", "feasible", "scene_seed", "scene_index", "split", "target", "reference", "direction",
               "hindsight", "twin", "candidate_index")


class PMAPLeRobotDataset:
    """PMAP samples of one LeRobotDataset directory (one split) written by ``PMAPWriter``."""

    def __init__(self, root: str | Path, repo_id: str | None = None, image_size: tuple[int, int] | None = None):
        # LeRobot's dataset code is imported where it is used (ARCHITECTURE.md)
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self.root = Path(root)
        if not (self.root / "meta" / "info.json").is_file():
            raise InvalidInputError(f"{self.root} is not a LeRobotDataset (meta/info.json missing)")
        self.meta = read_episode_meta(self.root)
        self.lerobot = LeRobotDataset(repo_id or f"local/{self.root.name}", root=self.root)
        eps = self.lerobot.meta.episodes
        self._bounds = [(int(eps[i]["dataset_from_index"]), int(eps[i]["dataset_to_index"])) for i in range(len(eps))]
        if len(self._bounds) != len(self.meta):
            raise InvalidInputError(f"{self.root}: {len(self._bounds)} episodes but {len(self.meta)} metadata lines")
        self._actions = np.asarray(self.lerobot.hf_dataset.with_format("numpy")[ACTION_KEY], dtype=np.float32)
        self.image_size = image_size
        self._images: np.ndarray | None = None  # (N, H, W, 3) uint8 frame-0 images, decoded once

    def _load_images(self) -> np.ndarray:
        """Decode every episode's pre-manipulation image in one bulk read (a per-item LeRobotDataset
        lookup costs ~50 ms, which starved training) and apply the scorer's resize once."""
        starts = [a for a, _ in self._bounds]
        frames = self.lerobot.hf_dataset.select(starts)[IMAGE_KEY]  # list of (3, H, W) float in [0, 1]
        out = []
        for x in frames:
            img = (np.asarray(x, dtype=np.float32).transpose(1, 2, 0) * 255.0).round().astype(np.uint8)
            out.append(resize_image(img, tuple(self.image_size)) if self.image_size is not None else img)
        return np.stack(out)

    def __len__(self) -> int:
        return len(self.meta)

    @property
    def labels(self) -> np.ndarray:
        return np.array([m["label"] for m in self.meta], dtype=np.int64)

    def ranking_groups(self) -> list[str]:
        """Per sample, the decision it belongs to: one scene (or its image twin), one instruction; the samples
        of a group differ in their trajectory only, as the N candidates of a reranker's decision do
        (``TrainConfig.ranking_weight``)."""
        keys = ("split", "scene_index", "twin", "swap")
        return [json.dumps([m.get(k) for k in keys] + [m["instruction"]]) for m in self.meta]

    def image(self, i: int) -> np.ndarray:
        """Frame 0 of episode ``i``, uint8 (H, W, 3), resized to ``image_size`` (the scorer's
        preprocessing, as the Reranker applies at inference)."""
        if self._images is None:
            self._images = self._load_images()
        return self._images[i]

    def trajectory(self, i: int) -> np.ndarray:
        a, b = self._bounds[i]
        return self._actions[a:b]

    def __getitem__(self, i: int):
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} samples")
        i = i % len(self)
        m = self.meta[i]
        meta = {k: str(m[k]) for k in META_FIELDS if k in m}
        pos = {o["name"]: o["init_pos"] for o in m.get("objects", [])}
        for key in ("target", "reference"):  # where the instruction's objects are (grounding supervision)
            if m.get(key) in pos:
                meta[f"{key}_xy"] = f"{pos[m[key]][0]:.5f},{pos[m[key]][1]:.5f}"
        if pos:  # every object of the scene, "name=x,y,z;..." [m] (identity supervision)
            meta["objects_xyz"] = ";".join(f"{name}={p[0]:.5f},{p[1]:.5f},{p[2]:.5f}" for name, p in pos.items())
            meta["objects_attr"] = ";".join(f"{o['name']}={o['colour']},{o['category']}" for o in m["objects"])
            radius = {o["name"]: _footprint_radius(o) for o in m["objects"]}
            meta["objects_radius"] = ";".join(f"{k}={r:.4f}" for k, r in radius.items() if r is not None)
        return Sample(self.image(i), m["instruction"], self.trajectory(i).copy(), int(m["label"]), meta)


def _footprint_radius(obj: dict) -> float | None:
    """An object's footprint radius [m]: recorded (``radius``), or its catalogue entry's for datasets written
    before it was recorded; None for a name the catalogue does not know."""
    if "radius" in obj:
        return float(obj["radius"])
    try:
        return get_object(obj["name"]).footprint_radius
    except UnknownNameError:
        return None


class ConcatPMAP:
    """PMAP datasets one after the other; a sample's ranking group is its part's, prefixed with the part, so two
    parts' scene numbers never meet in one group."""

    def __init__(self, parts: list[PMAPLeRobotDataset]):
        if not parts:
            raise InvalidInputError("ConcatPMAP needs at least one dataset")
        self.parts = list(parts)
        self._starts = np.cumsum([0] + [len(p) for p in self.parts])

    def __len__(self) -> int:
        return int(self._starts[-1])

    def _locate(self, i: int) -> tuple[PMAPLeRobotDataset, int]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} samples")
        i = i % len(self)
        k = int(np.searchsorted(self._starts, i, side="right") - 1)
        return self.parts[k], i - int(self._starts[k])

    def __getitem__(self, i: int):
        part, j = self._locate(i)
        return part[j]

    @property
    def labels(self) -> np.ndarray:
        return np.concatenate([p.labels for p in self.parts])

    def ranking_groups(self) -> list[str]:
        return [f"{k}:{g}" for k, p in enumerate(self.parts) for g in p.ranking_groups()]

    def image(self, i: int) -> np.ndarray:
        part, j = self._locate(i)
        return part.image(j)


def _split_dir(root: str | Path, split: str) -> Path:
    path = Path(root) / split
    if not path.is_dir():
        avail = sorted(p.name for p in Path(root).iterdir() if (p / "meta").is_dir()) if Path(root).is_dir() else []
        raise InvalidInputError(f"no split {split!r} under {root}; available: {avail}")
    return path


def load_split(split: str, image_size: tuple[int, int], root: str, repo_id_prefix: str | None = None,
               extra_train: list[str] | tuple[str, ...] = ()) -> PMAPLeRobotDataset | ConcatPMAP:
    """``<root>/<split>`` as a scorer dataset (the factory named by ``data.source``); for ``split`` ``train``,
    followed by the ``train`` split of each folder of ``extra_train``."""
    if isinstance(extra_train, str):
        raise InvalidInputError(f"data.options.extra_train must be a list of folders; got the string {extra_train!r}")
    path = _split_dir(root, split)
    repo_id = None if repo_id_prefix is None else f"{repo_id_prefix}-{split}"
    own = PMAPLeRobotDataset(path, repo_id=repo_id, image_size=tuple(image_size))
    if split != "train" or not extra_train:
        return own
    extra = [PMAPLeRobotDataset(_split_dir(r, "train"), image_size=tuple(image_size)) for r in extra_train]
    return ConcatPMAP([own, *extra])
