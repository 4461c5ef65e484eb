"""Record scripted-expert demonstrations of ``TabletopPanda`` as a LeRobotDataset (format v3.0).

Action representation (one for the whole project)
-------------------------------------------------
The env's action stays what it is: 7 joint position targets [rad] + a gripper command in [0, 1]
at 50 Hz. A demonstration is the expert's plan executed exactly as the reranker executes a winner
(``Executor.plan``: Pinocchio IK + Ruckig timing, 50 Hz joint targets). The dataset keeps that plan
at a lower *planning rate*, one frame every ``stride`` control steps (default 10, i.e. 5 Hz):

- frame ``i`` is taken after ``s_i = i * stride`` control steps: ``observation.state`` (8,) =
  ``agent_pos``, ``observation.environment_state`` (48,), optionally ``observation.image``;
- its ``action`` is the waypoint the plan commands one planning period later,
  ``(q_cmd[s_i + stride], gripper[s_i + stride])``: a *waypoint* of the executed joint trajectory,
  stored as the joint targets (``action_space="joint"``, (8,)) or as their forward kinematics, the
  end-effector pose (``action_space="ee"``, the default, (10,) = xyz + 6D rotation + gripper; see
  ``policies.lerobot_actions`` for why a small policy needs it).

A policy trained on these frames with an action chunk of ``H`` steps predicts the next ``H``
waypoints, ``H * stride * 0.02`` s of motion (H = 28 at 5 Hz: 5.6 s, a whole pick-up). A
chunk becomes a candidate end-effector trajectory (end-effector waypoints are one; joint waypoints
go through forward kinematics: ``policies.lerobot_source.chunk_to_trajectory``): the reranker checks and ranks
end-effector trajectories, and the winner is re-timed by Ruckig into 50 Hz joint targets for the env. Frames
continue for ``SETTLE_TIME`` after the plan ends (the targets then repeat), so a policy also learns
to stop. Only episodes in which the expert succeeded are kept.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import envs
from envs.tabletop.env import low_dim_obs, object_first
from policies.lerobot_actions import ACTION_SPACES, action_names, ee_action
from policies.lerobot_source import read_source_info, write_source_info
from policies.scripted_expert import ScriptedExpert
from reranker.errors import InvalidInputError
from reranker.executor import Executor
from reranker.progress import quiet_library_bars

# LeRobot's datasets package (pyarrow, Hugging Face datasets: seconds to import) is imported inside ``record``
# and ``merge``, so the episode helpers load without it.
STATE_NAMES = [f"joint_{i}" for i in range(1, 8)] + ["gripper"]
DEFAULT_STRIDE = 10  # control steps per dataset frame: 50 Hz / 10 = 5 Hz
CONTROL_HZ = 50


def dataset_features(image_size: tuple[int, int] | None, action_space: str = "joint") -> dict:
    """LeRobot feature spec; ``image_size`` (H, W) adds ``observation.image`` as an ``image`` feature."""
    names = action_names(action_space, STATE_NAMES)
    feats = {
        "observation.state": {"dtype": "float32", "shape": (8,), "names": STATE_NAMES},
        "observation.environment_state": {"dtype": "float32", "shape": (48,), "names": None},
        "action": {"dtype": "float32", "shape": (len(names),), "names": names},
    }
    if image_size is not None:
        feats["observation.image"] = {"dtype": "image", "shape": (*image_size, 3),
                                      "names": ["height", "width", "channels"]}
    return feats


@dataclass
class RecordStats:
    episodes: int = 0
    frames: int = 0
    expert_failures: int = 0
    plan_failures: int = 0
    seconds: float = 0.0


def _fresh(folder: str | Path, overwrite: bool) -> Path:
    """``folder`` as a Path that does not exist (removed first when ``overwrite``)."""
    folder = Path(folder)
    if folder.exists():
        if not overwrite:
            raise InvalidInputError(f"{folder} exists; pass overwrite=True (--overwrite) to replace it")
        shutil.rmtree(folder)
    return folder


def episode_frames(env, expert, executor, seed: int, stride: int, images: bool,
                   action_space: str = "joint", target_first: bool = False) -> list[dict] | None:
    """The frames of one expert episode from ``env.reset(seed=seed)``; None if the expert fails.

    ``target_first``: the instruction's object is put in the first slot of ``environment_state``
    (``object_first``), so a policy learns to pick up *the object in slot 0*, not a guess among them.
    """
    env.reset(seed=seed)
    u = env.unwrapped
    task = u.current_task.instruction
    traj = expert.plan(env)
    plan, _ = executor.plan(traj.data, u.joint_positions())
    if plan is None:
        return None
    K = len(plan.q)  # samples 0 .. K-1, sample 0 = where the robot is
    n_total = K - 1 + int(round(executor.config.settle_time * CONTROL_HZ))
    frames: list[dict] = []
    for s in range(0, n_total + 1):
        if s % stride == 0:
            k = min(s + stride, K - 1)
            obs = low_dim_obs(env)
            if action_space == "ee":
                action = ee_action(executor.robot, plan.q[k], plan.gripper[k])
            else:
                action = np.append(plan.q[k], plan.gripper[k])
            env_state = obs["environment_state"]
            if target_first:
                env_state = object_first(env_state, u.current_task.target)
            frame = {"observation.state": obs["agent_pos"],
                     "observation.environment_state": env_state,
                     "action": action.astype(np.float32),
                     "task": task}
            if images:
                frame["observation.image"] = u.egocentric_image()
            frames.append(frame)
        if s == n_total:
            break
        k = min(s + 1, K - 1)
        u.apply_action(np.append(plan.q[k], plan.gripper[k]))
    return frames if u.outcome().success else None


def record(root: str | Path, *, episodes: int, family: str | None = "pick_up", seed: int = 0,
           stride: int = DEFAULT_STRIDE, images: bool = False, repo_id: str = "local/tabletop_expert",
           n_objects: tuple[int, int] = (3, 6), action_space: str = "ee", target_first: bool = True,
           overwrite: bool = False, progress: bool = True) -> RecordStats:
    """Record ``episodes`` successful expert episodes (seeds ``seed, seed + 1, ...``) into ``root``, with one
    progress bar over the episodes (``progress``; LeRobot's per-episode bars are silenced)."""
    # LeRobot's dataset factories are imported where they are used (ARCHITECTURE.md)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if episodes < 1 or stride < 1:
        raise InvalidInputError(f"episodes and stride must be >= 1; got episodes={episodes}, stride={stride}")
    if action_space not in ACTION_SPACES:
        raise InvalidInputError(f"unknown action space {action_space!r}; valid: {list(ACTION_SPACES)}")
    if CONTROL_HZ % stride:
        raise InvalidInputError(f"stride must divide the control rate {CONTROL_HZ} Hz; got {stride}")
    root = _fresh(root, overwrite)
    env = gym.make(envs.FAMILY_IDS[family], n_objects=n_objects)
    image_size = tuple(env.unwrapped.image_size) if images else None
    ds = LeRobotDataset.create(repo_id=repo_id, fps=CONTROL_HZ // stride,
                               features=dataset_features(image_size, action_space),
                               root=root, use_videos=False, image_writer_threads=0)
    expert, executor = ScriptedExpert(), Executor()
    stats, t0, s = RecordStats(), time.perf_counter(), seed
    bar = tqdm(total=episodes, desc="lerobot-record", unit="episode", disable=not progress)
    with quiet_library_bars():
        while stats.episodes < episodes:
            frames = episode_frames(env, expert, executor, s, stride, images, action_space, target_first)
            s += 1
            if frames is None:
                stats.expert_failures += 1
                if stats.expert_failures > 2 * episodes + 10:
                    raise RuntimeError(f"the expert failed {stats.expert_failures} times; check the env")
                continue
            for f in frames:
                ds.add_frame(f)
            ds.save_episode()
            stats.episodes += 1
            stats.frames += len(frames)
            bar.update()
            bar.set_postfix(frames=stats.frames, expert_failures=stats.expert_failures)
        ds.finalize()
    bar.close()
    write_source_info(root, target_first=target_first)
    env.close()
    stats.seconds = time.perf_counter() - t0
    return stats


def merge(roots: list[str | Path], out: str | Path, *, repo_id: str = "local/tabletop_expert",
          overwrite: bool = False) -> int:
    """Concatenate recorded datasets (``record`` runs over disjoint seeds, e.g. one per core) into ``out``
    with LeRobot's ``aggregate_datasets``; returns the number of episodes. The sources must share features
    and fps (LeRobot checks)."""
    # LeRobot's dataset factories are imported where they are used (ARCHITECTURE.md)
    from lerobot.datasets.aggregate import aggregate_datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    roots = [Path(r) for r in roots]
    if len(roots) < 2:
        raise InvalidInputError(f"merge needs at least two datasets; got {len(roots)}")
    missing = [str(r) for r in roots if not (r / "meta" / "info.json").is_file()]
    if missing:
        raise InvalidInputError(f"not a LeRobot dataset (no meta/info.json): {missing}")
    out = _fresh(out, overwrite)
    layouts = {read_source_info(r).get("target_first", False) for r in roots}
    if len(layouts) > 1:
        raise InvalidInputError("the datasets disagree on target_first (reranker_source.json); record them alike")
    aggregate_datasets([f"{repo_id}_{k}" for k in range(len(roots))], repo_id, roots=roots, aggr_root=out)
    write_source_info(out, target_first=layouts.pop())
    return LeRobotDatasetMetadata(repo_id, root=out).total_episodes
