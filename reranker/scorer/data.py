"""Samples and datasets for the PMAP scorer: the interface, padding collate, and a synthetic task.

The dataset interface is deliberately small (``PMAPDataset``): ``len(ds)`` and ``ds[i]`` returning a
``Sample`` (or a mapping with the same keys):

============== ============================== ==================================================
field          type                           meaning
============== ============================== ==================================================
``image``      uint8 ndarray (H, W, 3)        RGB egocentric image before manipulation (HWC)
``instruction`` str                           the natural-language instruction
``trajectory`` float ndarray (T, 8)           planned end-effector trajectory (``reranker.trajectory``)
``label``      int in {0, 1}                  1 = aligned (success), 0 = hallucinated (failure)
``metadata``   dict[str, str] (optional)      e.g. ``task_family``, ``failure_family`` for error analysis
============== ============================== ==================================================

A LeRobotDataset-backed dataset only needs to yield these fields. ``collate`` validates each sample
(clear errors for a wrong J, NaN, a wrong image size...) and pads trajectories of different T with a
mask. ``SyntheticAlignmentDataset`` generates a small task whose label depends on the
trajectory-image-instruction relation (used by the tests and the CLI's ``synthetic`` source).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch

from reranker.errors import InvalidInputError, InvalidTrajectoryError, UnknownNameError
from reranker.scorer.camera import unproject_to_plane_np
from reranker.scorer.config import CameraConfig, DataConfig
from reranker.trajectory import J, validate_trajectory


@dataclass
class Sample:
    image: np.ndarray  # (H, W, 3) uint8
    instruction: str
    trajectory: np.ndarray  # (T, 8)
    label: int
    metadata: dict[str, str] = field(default_factory=dict)


class PMAPDataset(Protocol):
    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> Sample | Mapping[str, Any]: ...


@dataclass
class Batch:
    images: torch.Tensor  # (B, H, W, 3) uint8
    instructions: list[str]
    trajectories: torch.Tensor  # (B, T_max, 8) float32, zero after each length
    lengths: torch.Tensor  # (B,) int64
    labels: torch.Tensor  # (B,) int64
    metadata: list[dict[str, str]]
    encoder_images: torch.Tensor | None = None  # (B, h, w, 3) uint8 already resized for the image encoder

    @property
    def mask(self) -> torch.Tensor:  # (B, T_max) True = real waypoint
        return torch.arange(self.trajectories.shape[1])[None, :] < self.lengths[:, None]


def validate_image(image: Any, size: tuple[int, int], *, name: str = "image") -> np.ndarray:
    """Check an RGB uint8 HWC image of ``size`` (H, W)."""
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise InvalidInputError(f"{name} must be uint8 RGB (H, W, 3); got dtype {arr.dtype}")
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise InvalidInputError(f"{name} must be RGB with shape (H, W, 3) (HWC); got shape {arr.shape}")
    if tuple(arr.shape[:2]) != tuple(size):
        raise InvalidInputError(f"{name} must be {size[0]}x{size[1]} (H x W) as configured; got "
                                f"{arr.shape[0]}x{arr.shape[1]}")
    return arr


def resize_images(images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """uint8 (B, H, W, 3) -> uint8 (B, h, w, 3), bilinear with antialiasing: the scorer's one image
    preprocessing step, shared by training data and inference so both see the same pixels."""
    h, w = size
    if tuple(images.shape[1:3]) == (h, w):
        return images
    x = images.permute(0, 3, 1, 2).float()  # (B, 3, H, W)
    y = torch.nn.functional.interpolate(x, size=(h, w), mode="bilinear", antialias=True, align_corners=False)
    return y.permute(0, 2, 3, 1).round().clamp(0, 255).to(torch.uint8)


def resize_image(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``resize_images`` of one uint8 (H, W, 3) numpy image."""
    if tuple(image.shape[:2]) == tuple(size):
        return image
    return resize_images(torch.from_numpy(np.ascontiguousarray(image))[None], size)[0].numpy()


def as_sample(item: Sample | Mapping[str, Any]) -> Sample:
    if isinstance(item, Sample):
        return item
    if isinstance(item, Mapping):
        missing = {"image", "instruction", "trajectory", "label"} - set(item)
        if missing:
            raise InvalidInputError(f"a sample is missing field(s) {sorted(missing)}")
        return Sample(item["image"], item["instruction"], item["trajectory"], int(item["label"]),
                      dict(item.get("metadata") or {}))
    raise InvalidInputError(f"a sample must be a Sample or a mapping; got {type(item).__name__}")


def pad_trajectories(trajectories: Sequence[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
    """Validated (T_i, 8) arrays -> zero-padded (B, T_max, 8) float32 and lengths (B,)."""
    if len(trajectories) == 0:
        raise InvalidTrajectoryError(f"empty batch: pass at least one (T, {J}) trajectory")
    lengths = torch.tensor([len(t) for t in trajectories], dtype=torch.long)
    if all(len(t) == len(trajectories[0]) for t in trajectories):  # nothing to pad: one stacked copy
        return torch.from_numpy(np.stack(trajectories).astype(np.float32, copy=False)), lengths
    out = torch.zeros(len(trajectories), int(lengths.max()), J)
    for i, t in enumerate(trajectories):
        out[i, : len(t)] = torch.from_numpy(np.asarray(t, dtype=np.float32))
    return out, lengths


def collate(items: Sequence[Sample | Mapping[str, Any]], image_size: tuple[int, int]) -> Batch:
    """Validate and batch samples; trajectories are padded to the longest with ``lengths``."""
    if len(items) == 0:
        raise InvalidInputError("empty batch: collate needs at least one sample")
    samples = [as_sample(s) for s in items]
    images = [validate_image(s.image, image_size, name=f"sample[{i}].image") for i, s in enumerate(samples)]
    trajs = [validate_trajectory(s.trajectory, name=f"sample[{i}].trajectory") for i, s in enumerate(samples)]
    for i, s in enumerate(samples):
        if s.label not in (0, 1):
            raise InvalidInputError(f"sample[{i}].label must be 0 (hallucinated) or 1 (aligned); got {s.label}")
    x, lengths = pad_trajectories(trajs)
    return Batch(
        torch.from_numpy(np.stack(images)), [s.instruction for s in samples], x, lengths,
        torch.tensor([s.label for s in samples], dtype=torch.long), [dict(s.metadata) for s in samples],
    )


# --- synthetic task ------------------------------------------------------------------------------------

COLORS = {"red": (220, 40, 40), "green": (40, 180, 60), "blue": (40, 70, 220), "yellow": (230, 210, 40)}
TEMPLATES = ("pick up the {} block", "grasp the {} cube", "lift the {} block from the table", "take the {} cube")
Z_TABLE = 0.02  # [m] grasp height
QUAT_DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # (qx, qy, qz, qw): hand z pointing down
# A top-down pinhole camera 1 m above the workspace centre (image up = base +x, image right = base -y):
# the 224-px image spans x in about [0.3, 0.7] m and y in [-0.2, 0.2] m at the table.
SYNTHETIC_CAMERA = CameraConfig(pos=(0.5, 0.0, 1.0), target=(0.5, 0.0, 0.0), fovy_deg=23.0, up=(1.0, 0.0, 0.0))


class SyntheticAlignmentDataset:
    """Top-down scenes with coloured blocks; label 1 iff the trajectory ends on the instructed block.

    The scene is seen by ``SYNTHETIC_CAMERA`` (a pinhole, ``camera.py``): blocks are drawn in image cells and
    every trajectory goes to the base-frame point under a pixel (``pixel_to_base``), so a glimpse model given
    that camera looks at the right pixels. Each scene has ``n_objects`` blocks of distinct colours and one
    size; the instruction names one of them. Aligned trajectories descend onto the named block and close the
    gripper; hallucinated ones end on another block (``failure_family = object_grounding``, a share
    ``wrong_object_frac`` of them) or on empty table (``missed_target``). With ``wrong_object_frac = 1`` and
    two objects, trajectory and instruction alone say nothing: only the image decides the label.
    ``shuffle_labels`` permutes the labels (the chance-level control of the learning tests).
    """

    camera = SYNTHETIC_CAMERA

    def __init__(self, n: int, *, seed: int, image_size: tuple[int, int] = (224, 224), n_objects: int = 2,
                 T_range: tuple[int, int] = (24, 64), shuffle_labels: bool = False,
                 wrong_object_frac: float = 0.7) -> None:
        if not 1 <= n_objects <= len(COLORS):
            raise InvalidInputError(f"n_objects must be in [1, {len(COLORS)}]; got {n_objects}")
        rng = np.random.default_rng(seed)
        self.image_size = tuple(image_size)
        self.samples = [self._make(rng, i % 2, n_objects, T_range, wrong_object_frac) for i in range(n)]
        if shuffle_labels:
            perm = rng.permutation(n)
            labels = [self.samples[j].label for j in perm]
            for s, lab in zip(self.samples, labels, strict=True):
                s.label = lab

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> Sample:
        return self.samples[index]

    def pixel_to_base(self, row: float, col: float) -> tuple[float, float]:
        """The base-frame (x, y) [m] on the table (z = ``Z_TABLE``) seen at pixel (row, col)."""
        H, W = self.image_size
        p = unproject_to_plane_np(self.camera, np.array([[col / W, row / H]]), Z_TABLE, aspect=W / H)[0]
        return float(p[0]), float(p[1])

    def _make(self, rng: np.random.Generator, label: int, n_objects: int, T_range: tuple[int, int],
              wrong_object_frac: float) -> Sample:
        H, W = self.image_size
        grid = 4
        ch, cw = H // grid, W // grid
        side = max(2, min(ch, cw) * 2 // 3)
        image = np.full((H, W, 3), 150, np.uint8) + rng.integers(0, 12, (H, W, 3), dtype=np.uint8)
        colors = rng.choice(list(COLORS), n_objects, replace=False)
        cells = rng.choice(grid * grid, n_objects, replace=False)
        boxes = []
        for c, cell in zip(colors, cells, strict=True):
            r0 = (cell // grid) * ch + rng.integers(0, ch - side + 1)
            c0 = (cell % grid) * cw + rng.integers(0, cw - side + 1)
            image[r0 : r0 + side, c0 : c0 + side] = COLORS[c]
            boxes.append((r0, c0))
        target = int(rng.integers(n_objects))
        instruction = str(rng.choice(TEMPLATES)).format(colors[target])

        def on_box(k: int) -> tuple[float, float]:
            r0, c0 = boxes[k]
            return r0 + side * rng.uniform(0.25, 0.75), c0 + side * rng.uniform(0.25, 0.75)

        if label == 1:
            end, family = on_box(target), "none"
        elif n_objects > 1 and rng.uniform() < wrong_object_frac:
            other = [k for k in range(n_objects) if k != target]
            end, family = on_box(int(rng.choice(other))), "object_grounding"
        else:  # an empty cell of the table
            free = [k for k in range(grid * grid) if k not in set(cells.tolist())]
            cell = int(rng.choice(free))
            end = ((cell // grid + rng.uniform(0.3, 0.7)) * ch, (cell % grid + rng.uniform(0.3, 0.7)) * cw)
            family = "missed_target"
        T = int(rng.integers(T_range[0], T_range[1] + 1))
        traj = self._trajectory(rng, self.pixel_to_base(*end), T)
        return Sample(image, instruction, traj, label, {"task_family": "pick", "failure_family": family})

    @staticmethod
    def _trajectory(rng: np.random.Generator, end_xy: tuple[float, float], T: int) -> np.ndarray:
        start = np.array([rng.uniform(0.30, 0.70), rng.uniform(-0.20, 0.20), rng.uniform(0.25, 0.4)])
        above = np.array([end_xy[0], end_xy[1], 0.12])
        goal = np.array([end_xy[0], end_xy[1], Z_TABLE])
        s = np.linspace(0.0, 1.0, T)
        s_move = np.clip(s / 0.7, 0, 1)
        s_down = np.clip((s - 0.7) / 0.2, 0, 1)
        ease = lambda u: 10 * u**3 - 15 * u**4 + 6 * u**5  # noqa: E731 - minimum-jerk profile
        p = start + ease(s_move)[:, None] * (above - start) + ease(s_down)[:, None] * (goal - above)  # (T, 3) [m]
        p += rng.normal(0, 0.002, p.shape)
        yaw = rng.uniform(-0.3, 0.3) * s  # (T,) [rad] about the base z axis
        quat = np.stack([np.cos(yaw / 2), np.sin(yaw / 2), np.zeros(T), np.zeros(T)], 1)  # Rz(yaw) * QUAT_DOWN
        grip = (s >= 0.9).astype(np.float64)  # (T,) close at the bottom
        return np.concatenate([p, quat, grip[:, None]], 1)  # (T, 8)


# --- data sources of the CLI ----------------------------------------------------------------------------


def load_split(cfg: DataConfig, split: str, image_size: tuple[int, int]) -> PMAPDataset:
    """A split from ``cfg.source``: ``synthetic`` or ``package.module:factory`` called as
    ``factory(split=split, image_size=image_size, **cfg.options)``."""
    if cfg.source == "synthetic":
        opts = dict(cfg.options)
        sizes = opts.pop("sizes", {"train": 2000, "val": 500, "test": 500})
        seeds = {"train": 0, "val": 1, "test": 2}
        if split not in sizes:
            raise UnknownNameError(f"synthetic split {split!r} unknown; valid: {sorted(sizes)}")
        base_seed = int(opts.pop("seed", 0))
        return SyntheticAlignmentDataset(int(sizes[split]), seed=base_seed * 10 + seeds.get(split, 3),
                                         image_size=image_size, **opts)
    if ":" not in cfg.source:
        raise UnknownNameError(f"data.source must be 'synthetic' or 'package.module:factory'; got {cfg.source!r}")
    module_name, func_name = cfg.source.split(":", 1)
    try:
        factory = getattr(importlib.import_module(module_name), func_name)
    except (ImportError, AttributeError) as e:
        raise UnknownNameError(f"cannot import data source {cfg.source!r}: {e}") from e
    return factory(split=split, image_size=image_size, **cfg.options)
