"""PMAP samples from real robot data: any LeRobotDataset with per-episode success labels.

The way SP-RT-1-Traj was built from RT-1: per episode, the first frame's camera image is the
pre-manipulation image, the task string the instruction, the end-effector trajectory comes from the
recorded states (``trajectory_from="state"``: position, quaternion and gripper columns) or from
integrated actions (``"actions"``: p[t+1] = p[t] + dp[t], R[t+1] = exp(dr[t]) R[t] in the base frame,
starting from the first state's pose, or from ``start_pose`` when the dataset has no EE state), and the
label from a labels file (CSV ``episode_index,label`` with a header, or JSON ``{"<episode>": 0|1}``).
Episodes without a label are skipped. The result is written with the same writer as simulated data.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from reranker.dataset.lerobot_io import PMAPWriter
from reranker.errors import InvalidInputError
from reranker.trajectory import validate_trajectory

TRAJECTORY_SOURCES = ("state", "actions")
ROTATION_FORMATS = ("rotvec", "rpy")


@dataclass(frozen=True)
class ImportConfig:
    image_key: str | None = None  # None: the dataset's first camera key
    trajectory_from: str = "state"
    state_key: str = "observation.state"
    state_pos_cols: tuple[int, int, int] = (0, 1, 2)  # [m]
    state_quat_cols: tuple[int, int, int, int] = (3, 4, 5, 6)  # (qx, qy, qz, qw)
    state_gripper_col: int | None = 7
    action_key: str = "action"
    action_pos_cols: tuple[int, int, int] = (0, 1, 2)  # delta position per step [m]
    action_rot_cols: tuple[int, int, int] = (3, 4, 5)  # delta rotation per step [rad]
    action_rotation: str = "rotvec"
    action_gripper_col: int | None = 6  # absolute gripper command
    gripper_closed_value: float = 1.0  # raw value meaning "closed" (the other end of gripper_range is open)
    gripper_range: tuple[float, float] = (0.0, 1.0)
    start_pose: tuple[float, ...] | None = None  # (x, y, z, qx, qy, qz, qw) when there is no EE state

    def __post_init__(self):
        if self.trajectory_from not in TRAJECTORY_SOURCES:
            raise InvalidInputError(f"trajectory_from must be one of {TRAJECTORY_SOURCES}; got "
                                    f"{self.trajectory_from!r}")
        if self.action_rotation not in ROTATION_FORMATS:
            raise InvalidInputError(f"action_rotation must be one of {ROTATION_FORMATS}; got {self.action_rotation!r}")
        lo, hi = self.gripper_range
        if not lo < hi or self.gripper_closed_value not in (lo, hi):
            raise InvalidInputError(f"gripper_range must be (open/closed low, high) with low < high and "
                                    f"gripper_closed_value one of them; got {self.gripper_range}, "
                                    f"{self.gripper_closed_value}")
        if self.start_pose is not None and len(self.start_pose) != 7:
            raise InvalidInputError(f"start_pose must be (x, y, z, qx, qy, qz, qw); got {self.start_pose}")


def read_labels(path: str | Path) -> dict[int, int]:
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"labels file {path} does not exist")
    if path.suffix == ".json":
        raw = json.loads(path.read_text())
        items = raw.items()
    else:
        with path.open() as f:
            rows = list(csv.DictReader(f))
        if rows and not {"episode_index", "label"} <= set(rows[0]):
            raise InvalidInputError(f"{path}: CSV needs columns episode_index,label; got {list(rows[0])}")
        items = [(r["episode_index"], r["label"]) for r in rows]
    out = {}
    for k, v in items:
        lab = int(float(v))
        if lab not in (0, 1):
            raise InvalidInputError(f"{path}: label of episode {k} must be 0 or 1; got {v!r}")
        out[int(k)] = lab
    return out


def _gripper(raw: np.ndarray, cfg: ImportConfig) -> np.ndarray:
    lo, hi = cfg.gripper_range
    g = np.clip((raw - lo) / (hi - lo), 0.0, 1.0)
    return g if cfg.gripper_closed_value == hi else 1.0 - g


def trajectory_from_frames(state: np.ndarray | None, action: np.ndarray | None, cfg: ImportConfig) -> np.ndarray:
    """(T, 8) from an episode's states (T, S) or actions (T, A); see the module docstring."""
    if cfg.trajectory_from == "state":
        if state is None:
            raise InvalidInputError(f"trajectory_from='state' needs the '{cfg.state_key}' feature")
        p = state[:, list(cfg.state_pos_cols)]
        q = state[:, list(cfg.state_quat_cols)]
        g = (_gripper(state[:, cfg.state_gripper_col], cfg) if cfg.state_gripper_col is not None
             else np.zeros(len(state)))
        return validate_trajectory(np.concatenate([p, q, g[:, None]], axis=1))
    if action is None:
        raise InvalidInputError(f"trajectory_from='actions' needs the '{cfg.action_key}' feature")
    if cfg.start_pose is not None:
        p0, q0 = np.asarray(cfg.start_pose[:3], float), np.asarray(cfg.start_pose[3:], float)
    elif state is not None:
        p0, q0 = state[0, list(cfg.state_pos_cols)], state[0, list(cfg.state_quat_cols)]
    else:
        raise InvalidInputError("trajectory_from='actions' needs a start pose: a state feature or start_pose")
    dp = action[:, list(cfg.action_pos_cols)]
    dr = action[:, list(cfg.action_rot_cols)]
    steps = Rotation.from_rotvec(dr) if cfg.action_rotation == "rotvec" else Rotation.from_euler("xyz", dr)
    R = [Rotation.from_quat(q0)]
    for k in range(len(action) - 1):
        R.append(steps[k] * R[-1])
    p = p0 + np.concatenate([np.zeros((1, 3)), np.cumsum(dp[:-1], axis=0)])  # (T, 3): pose before each action
    q = np.stack([r.as_quat() for r in R])
    g = (_gripper(action[:, cfg.action_gripper_col], cfg) if cfg.action_gripper_col is not None
         else np.zeros(len(action)))
    return validate_trajectory(np.concatenate([p, q, g[:, None]], axis=1))


def import_lerobot(repo_id: str, root: str | Path, labels: str | Path, out: str | Path,
                   config: ImportConfig = ImportConfig(), *, out_repo_id: str | None = None) -> int:
    """Write the labelled episodes of ``LeRobotDataset(repo_id, root)`` as a PMAP dataset at ``out``."""
    # LeRobot's dataset code is imported where it is used (ARCHITECTURE.md)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = LeRobotDataset(repo_id, root=root)
    labs = read_labels(labels)
    cams = src.meta.camera_keys
    key = config.image_key or (cams[0] if cams else None)
    if key is None or key not in src.features:
        raise InvalidInputError(f"image_key {key!r} not in the dataset; camera keys: {cams}")
    h, w = src.features[key]["shape"][:2]
    writer = None
    hf = src.hf_dataset.with_format("numpy")
    cols = {k: np.asarray(hf[k]) for k in (config.state_key, config.action_key) if k in src.features}
    eps = src.meta.episodes
    n = 0
    for e in range(src.meta.total_episodes):
        if e not in labs:
            continue
        a, b = int(eps[e]["dataset_from_index"]), int(eps[e]["dataset_to_index"])
        first = src[a]
        image = (first[key].permute(1, 2, 0).numpy() * 255.0).round().astype(np.uint8)
        state = cols.get(config.state_key)
        state = None if state is None else state[a:b].astype(np.float64)
        action = cols.get(config.action_key)
        action = None if action is None else action[a:b].astype(np.float64)
        traj = trajectory_from_frames(state, action, config)
        if writer is None:
            writer = PMAPWriter(out, out_repo_id or f"{repo_id}-pmap", fps=int(src.fps), image_size=(h, w))
        s0 = np.zeros(8, np.float32) if state is None else np.resize(state[0].astype(np.float32), 8)
        writer.add(image, s0, traj, labs[e], first["task"], {
            "instruction": first["task"], "task_family": "real", "template_id": "", "template_group": "",
            "label": labs[e], "candidate_family": "recorded", "failure_reason": "none" if labs[e] else "unknown",
            "exec_status": "recorded", "feasible": True, "source_repo_id": repo_id, "source_episode": e,
            "trajectory_from": config.trajectory_from})
        n += 1
    if writer is None:
        raise InvalidInputError(f"no episode of {repo_id} has a label in {labels}")
    writer.close(card=f"# PMAP samples imported from `{repo_id}`\n\n{n} labelled episodes; first frame of "
                      f"`{key}` as the pre-manipulation image, the task as the instruction, the end-effector "
                      f"trajectory from the {config.trajectory_from}, labels from `{Path(labels).name}`.\n"
                      f"Command: `reranker import-lerobot`. Config: `{config}`\n")
    return n
