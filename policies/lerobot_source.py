"""Any LeRobot ``PreTrainedPolicy`` as a candidate source (``policies.candidates.CandidateSource``).

The base policy's action is a waypoint at its own planning rate (``reranker.lerobot_data.record``:
5 Hz), either joint-space (``joint``: 7 joint targets [rad] + gripper in [0, 1]) or end-effector
(``ee``: xyz [m] + 6D rotation + gripper, ``policies.lerobot_actions``); the action's length
says which. One sampled action chunk ``a_1 .. a_H`` becomes one candidate end-effector trajectory
(``chunk_to_trajectory``):

    x_0 = (FK(q_now), g_1),   x_h = (FK(a_h[:7]), g_h)  or  (a_h[:3], quat(a_h[3:9]), g_h),
    g_h = 1 if the sampled gripper >= 0.5 else 0

so the reranker checks and ranks end-effector trajectories (T = H + 1 + k, starting where the robot is),
and the executor re-times the winner with Ruckig. When ``x_1`` is farther from where the robot is than one
approach step (``APPROACH_STEP_M``, ``APPROACH_STEP_RAD``), straight-line waypoints (positions linear,
orientations slerped) are put between ``x_0`` and ``x_1`` so that no step is larger (``approach``). A policy
trained from one start state predicts a first waypoint near it: from anywhere else (after a first motion
that did not succeed) that first step was up to 0.37 m and 1.3 rad, which the checker's IK reads as a
branch flip (a joint step over ``IKConfig.max_joint_jump_rad``), and every one of the N candidates was refused
(``benchmarks/results/lerobot.md``). From the start state the first step is a policy step and nothing
changes. The gripper is snapped to open / closed because the executor treats every gripper change as a
dwell (arm at rest while the fingers move); a sampled gripper that wobbles by 1e-3 would otherwise stop the
arm at every waypoint.

Sampling (``LeRobotSource.sample_history``):

- **stochastic** policies (Diffusion, anything whose samples differ): the observation history is
  repeated N times and the policy predicts N chunks in one batch, under a torch RNG seeded from
  the caller's ``np.random.Generator`` (``torch.random.fork_rng``: the global RNG is untouched).
  A Diffusion policy's N initial noises are drawn row by row, each from its own generator
  (``row_noise``), so row i of the batch is the chunk that one call with that noise gives (exactly,
  with DDIM, whose steps add no noise; in distribution with DDPM). ``denoising_steps`` overrides
  its ``num_inference_steps`` (fewer steps, less time; ``benchmarks/results/lerobot_steps.md``);
  ``from_pretrained`` takes it, when not given, from the policy's ``reranker_source.json`` (the shipped
  base records 2: its proposals picked their object as often as at its own 10 steps), else the policy's own;
- **deterministic** policies (ACT at inference: its latent is zero) give one chunk, whose
  trajectory goes through ``PerturbationSource`` (Gaussian perturbation around the plan).

Target-first policies (``target_first``; recorded with ``record(..., target_first=True)``, the
default) were shown the instruction's object in the first slot of ``environment_state``: they pick up
*the object in slot 0* and never read the instruction. The source then proposes for every object of
the scene: row i of the batch gets object ``o_i`` moved to slot 0, the objects dealt to the N rows in
a seeded random order, each object ``N // k`` or ``N // k + 1`` times (k objects). Which object the
instruction means is the reranker's to find out. ``Candidate.info["object"]`` is the scene index.

The observation is normalised by the base policy's own saved preprocessor and the chunk is
un-normalised by its saved postprocessor; the caller deals in physical units only.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from envs.tabletop.env import MAX_OBJECTS, SLOT, low_dim_obs, object_first
from policies.candidates import Candidate, Observation, PerturbationConfig, PerturbationSource, check_n
from policies.lerobot_actions import EE_DIM, action_space_of, ee_to_xyzquat
from reranker.errors import InvalidInputError
from reranker.robots import load_robot

OBS_STATE = "observation.state"
OBS_ENV_STATE = "observation.environment_state"
OBS_IMAGE = "observation.image"
OBS_IMAGES = "observation.images"
GRIPPER_CLOSED = 0.5  # a sampled gripper command >= this is "closed" (1), below it "open" (0)
# The largest step of the approach from where the robot is to a chunk's first waypoint (``approach``): a policy
# step is up to ~8 cm and ~0.2 rad (the shipped base's 5 Hz waypoints); a rotation step half the IK's branch-flip
# threshold (``IKConfig.max_joint_jump_rad``, 0.5 rad) keeps a straight-line approach on one IK branch.
APPROACH_STEP_M = 0.1  # [m]
APPROACH_STEP_RAD = 0.25  # [rad]
DETERMINISTIC_TYPES = frozenset({"act"})  # LeRobot policy types whose inference is deterministic
SAMPLING_MODES = ("auto", "stochastic", "perturb")


@dataclass(frozen=True)
class LeRobotObservation(Observation):
    """An ``Observation`` plus the object poses (``environment_state`` (48,)) that a state policy reads."""

    environment_state: np.ndarray | None = None


def load_base_policy(path: str | Path, device: str = "cpu"):
    """(policy, preprocessor, postprocessor) of a LeRobot policy saved at ``path`` (``pretrained_model``)."""
    # LeRobot's policy factories are imported where they are used (ARCHITECTURE.md)
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    path = Path(path)
    if not (path / "config.json").is_file():
        raise InvalidInputError(f"no LeRobot policy at {path} (expected config.json there; pass the "
                                "checkpoint's pretrained_model folder)")
    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.device = device
    policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
    policy.eval()
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(path),
                                         preprocessor_overrides={"device_processor": {"device": device}})
    return policy, pre, post


def snap_gripper(g: np.ndarray) -> np.ndarray:
    return (np.asarray(g) >= GRIPPER_CLOSED).astype(np.float64)


def approach(x0: np.ndarray, x1: np.ndarray, max_step_m: float = APPROACH_STEP_M,
             max_step_rad: float = APPROACH_STEP_RAD) -> np.ndarray:
    """The waypoints (k, 8) strictly between the poses ``x0`` and ``x1`` (8,) on the straight line (positions
    linear, orientations slerped along the shorter arc, the gripper ``x1``'s), as few as keep every step within
    ``max_step_m`` and ``max_step_rad``; (0, 8) when the step is within both already."""
    p0, p1 = np.asarray(x0[:3], dtype=np.float64), np.asarray(x1[:3], dtype=np.float64)
    q0, q1 = unit_quat(x0[3:7]), unit_quat(x1[3:7])
    dot = float(np.dot(q0, q1))
    if dot < 0.0:  # the same rotation: the shorter arc
        q1, dot = -q1, -dot
    angle = 2.0 * np.arccos(min(1.0, dot))
    k = int(np.ceil(max(np.linalg.norm(p1 - p0) / max_step_m, angle / max_step_rad) - 1e-9))
    if k <= 1:
        return np.zeros((0, 8))
    s = np.arange(1, k) / k  # (k - 1,)
    out = np.empty((k - 1, 8))
    out[:, :3] = p0 + s[:, None] * (p1 - p0)
    half = angle / 2.0
    if np.sin(half) < 1e-9:
        out[:, 3:7] = q0
    else:
        w0, w1 = np.sin((1 - s) * half) / np.sin(half), np.sin(s * half) / np.sin(half)
        out[:, 3:7] = w0[:, None] * q0 + w1[:, None] * q1
    out[:, 3:7] /= np.linalg.norm(out[:, 3:7], axis=1, keepdims=True)
    out[:, 7] = x1[7]
    return out


def unit_quat(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q)


def chunk_to_trajectory(robot, chunk: np.ndarray, q_now: np.ndarray, *, max_step_m: float = APPROACH_STEP_M,
                        max_step_rad: float = APPROACH_STEP_RAD) -> np.ndarray:
    """(H, nq + 1) joint waypoints [rad] + gripper, or (H, 10) end-effector waypoints, -> the (H + 1 + k, 8)
    end-effector trajectory from ``q_now``: where the robot is, the ``k`` approach waypoints to the first
    waypoint (``approach``; none when it is within one step), then the chunk's waypoints."""
    chunk = np.asarray(chunk, dtype=np.float64)
    nq = robot.nq
    if chunk.ndim != 2 or chunk.shape[1] not in (nq + 1, EE_DIM):
        raise InvalidInputError(f"an action chunk must be (H, {nq + 1}) = joint targets + gripper or (H, {EE_DIM}) "
                                f"= end-effector xyz + 6D rotation + gripper; got {chunk.shape}")
    if not np.all(np.isfinite(chunk)):
        raise InvalidInputError("the action chunk has non-finite values")
    x = np.empty((len(chunk) + 1, 8))
    x[0, :7] = robot.fk_xyzquat(np.asarray(q_now, dtype=np.float64)[:nq])
    if action_space_of(chunk.shape[1], nq) == "ee":
        x[1:, :7] = ee_to_xyzquat(chunk)
    else:
        for t, qt in enumerate(chunk[:, :nq]):
            x[t + 1, :7] = robot.fk_xyzquat(qt)
    g = snap_gripper(chunk[:, -1])  # (H,)
    x[:, 7] = np.concatenate([g[:1], g])
    between = approach(x[0], x[1], max_step_m, max_step_rad)
    return np.vstack([x[:1], between, x[1:]]) if len(between) else x


def observation_to_frame(observation: Observation, needs_env_state: bool) -> dict[str, torch.Tensor]:
    """One raw LeRobot frame (``observation.*`` tensors with a batch dim of 1) from an ``Observation``."""
    frame = {OBS_STATE: torch.as_tensor(np.asarray(observation.state, dtype=np.float32))[None]}
    if observation.image is not None:
        img = torch.as_tensor(np.asarray(observation.image)).permute(2, 0, 1).float() / 255.0  # (3, H, W)
        frame[OBS_IMAGE] = img[None]
    if needs_env_state:
        env_state = getattr(observation, "environment_state", None)
        if env_state is None and observation.env is not None:
            env_state = low_dim_obs(observation.env)["environment_state"]
        if env_state is None:
            raise InvalidInputError("the base policy reads observation.environment_state: pass a "
                                    "LeRobotObservation with environment_state, or an Observation with env")
        frame[OBS_ENV_STATE] = torch.as_tensor(np.asarray(env_state, dtype=np.float32))[None]
    return frame


SOURCE_INFO = "reranker_source.json"  # beside a dataset's meta/ or in a policy's pretrained_model folder


def write_source_info(folder: str | Path, *, target_first: bool, denoising_steps: int | None = None) -> Path:
    """Record how ``environment_state`` is laid out, for the candidate source of a policy trained on it, and
    (``denoising_steps``) how many denoising steps a Diffusion policy samples its candidates with by default
    (a step count measured to keep its proposals' quality: ``benchmarks/bench_lerobot_steps.py``)."""
    path = Path(folder) / SOURCE_INFO
    info: dict = {"target_first": bool(target_first)}
    if denoising_steps is not None:
        info["denoising_steps"] = denoising_steps
    _check_source_info(info, path)
    path.write_text(json.dumps(info) + "\n")
    return path


def _check_source_info(info, path: Path) -> None:
    expected = '{"target_first": true|false, "denoising_steps": an integer >= 1 (optional)}'
    if not isinstance(info, dict) or not isinstance(info.get("target_first", False), bool):
        raise InvalidInputError(f"{path} must hold {expected}; got {info!r}")
    steps = info.get("denoising_steps")
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps < 1):
        raise InvalidInputError(f"{path}: denoising_steps must be an integer >= 1; got {steps!r} (expected {expected})")


def read_source_info(folder: str | Path) -> dict:
    path = Path(folder) / SOURCE_INFO
    if not path.is_file():
        return {}
    try:
        info = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise InvalidInputError(f"{path} is not valid JSON ({e}); expected e.g. {{\"target_first\": true}}") from None
    _check_source_info(info, path)
    return info


def source_info(path: str | Path) -> dict:
    """How a base policy saved at ``path`` reads ``environment_state``: ``reranker_source.json`` in the
    policy folder, else beside the dataset its ``train_config.json`` names (lerobot-train saves one in
    every checkpoint), else ``{}`` (scene order)."""
    path = Path(path)
    if (path / SOURCE_INFO).is_file():
        return read_source_info(path)
    train_cfg = path / "train_config.json"
    if train_cfg.is_file():
        root = (json.loads(train_cfg.read_text()).get("dataset") or {}).get("root")
        if root and (Path(root) / SOURCE_INFO).is_file():
            return read_source_info(root)
    return {}


def trained_target_first(path: str | Path, override: bool | None = None) -> bool:
    """``override``, or when None whether the policy at ``path`` was trained target first (``source_info``)."""
    return source_info(path).get("target_first", False) if override is None else bool(override)


def recorded_denoising_steps(path: str | Path, override: int | None = None) -> int | None:
    """``override``, or when None the denoising steps recorded for the policy at ``path`` (``source_info``;
    None when none is recorded: the policy's own ``num_inference_steps``)."""
    return source_info(path).get("denoising_steps") if override is None else override


def deal_objects(environment_state: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,) scene indices of the objects present in ``environment_state`` (presence flag = a slot's last
    float), dealt in a random order: each object ``n // k`` or ``n // k + 1`` times."""
    present = np.flatnonzero(np.asarray(environment_state).reshape(MAX_OBJECTS, SLOT)[:, -1] > 0.5)
    if len(present) == 0:
        raise InvalidInputError("environment_state has no object (every presence flag is 0): nothing to propose for")
    order = rng.permutation(present)
    return order[np.arange(n) % len(order)]


def target_first_rows(frame: dict[str, torch.Tensor], objects: np.ndarray) -> dict[str, torch.Tensor]:
    """``frame`` ((1, ...) tensors) as len(objects) rows, row i with object ``objects[i]`` in slot 0."""
    env = frame[OBS_ENV_STATE][0].cpu().numpy()
    rows = torch.as_tensor(np.stack([object_first(env, int(k)) for k in objects]), dtype=frame[OBS_ENV_STATE].dtype)
    return {**frame, OBS_ENV_STATE: rows.to(frame[OBS_ENV_STATE].device)}


class _FixedPlan:
    """A ``PlanSource`` that returns one precomputed trajectory (the deterministic policy's plan)."""

    def __init__(self, trajectory: np.ndarray):
        self.trajectory = trajectory

    def plan(self, observation, rng) -> np.ndarray:
        return self.trajectory


class LeRobotSource:
    """N candidate end-effector trajectories from a LeRobot policy; see the module docstring.

    ``chunk_steps``: waypoints per candidate (default: the policy's ``n_action_steps``).
    """

    def __init__(self, policy, preprocessor, postprocessor, *, robot="panda", sampling: str = "auto",
                 perturbation: PerturbationConfig | None = None, chunk_steps: int | None = None,
                 target_first: bool = False, denoising_steps: int | None = None):
        if sampling not in SAMPLING_MODES:
            raise InvalidInputError(f"sampling must be one of {SAMPLING_MODES}; got {sampling!r}")
        self.policy, self.preprocessor, self.postprocessor = policy, preprocessor, postprocessor
        self.robot = load_robot(robot)
        cfg = policy.config
        action = cfg.output_features.get("action")
        if action is None or len(action.shape) != 1:
            raise InvalidInputError(f"the base policy has no vector action feature; got {action}")
        try:
            self.action_space = action_space_of(int(action.shape[0]), self.robot.nq)
        except InvalidInputError as e:
            raise InvalidInputError(f"the base policy's action does not fit robot '{self.robot.name}': {e}") from None
        self.deterministic = sampling == "perturb" or (sampling == "auto" and cfg.type in DETERMINISTIC_TYPES)
        self.perturbation = perturbation or PerturbationConfig()
        self.chunk_steps = chunk_steps or getattr(cfg, "n_action_steps", None)
        self.n_obs_steps = int(getattr(cfg, "n_obs_steps", 1) or 1)
        self.needs_env_state = cfg.env_state_feature is not None
        self.image_keys = list(cfg.image_features)
        if target_first and not self.needs_env_state:
            raise InvalidInputError("target_first needs a base policy that reads observation.environment_state")
        self.target_first = bool(target_first)
        self.diffusion = getattr(policy, "diffusion", None) if cfg.type == "diffusion" else None
        if denoising_steps is not None:
            if self.diffusion is None or isinstance(denoising_steps, bool) or int(denoising_steps) != denoising_steps \
                    or not 1 <= denoising_steps <= self.diffusion.noise_scheduler.config.num_train_timesteps:
                raise InvalidInputError(f"denoising_steps must be an integer in [1, num_train_timesteps] for a "
                                        f"Diffusion policy; got {denoising_steps!r} for a '{cfg.type}' policy")
            self.diffusion.num_inference_steps = int(denoising_steps)

    @classmethod
    def from_pretrained(cls, path: str | Path, *, device: str = "cpu", target_first: bool | None = None,
                        denoising_steps: int | None = None, **kwargs) -> LeRobotSource:
        """``target_first=None``: as the policy was trained (``trained_target_first``); ``denoising_steps=None``:
        as recorded for it (``recorded_denoising_steps``), else its own."""
        return cls(*load_base_policy(path, device), target_first=trained_target_first(path, target_first),
                   denoising_steps=recorded_denoising_steps(path, denoising_steps), **kwargs)

    # ------------------------------------------------------------------ the CandidateSource interface
    def sample(self, observation: Observation, n: int, rng: np.random.Generator) -> list[Candidate]:
        """N candidates for one observation; its history window is filled with copies of it (as
        LeRobot's own queues are after ``reset``)."""
        frame = observation_to_frame(observation, self.needs_env_state)
        return self.sample_history([frame], n, rng, observation=observation)

    def sample_history(self, history: Sequence[dict[str, torch.Tensor]], n: int, rng: np.random.Generator, *,
                       observation: Observation | None = None) -> list[Candidate]:
        """N candidates from raw frames, oldest first (the last is now); frames hold (1, ...) tensors.

        Only the last ``n_obs_steps`` frames are used; fewer are padded with copies of the oldest.
        """
        n = check_n(n)
        if not history:
            raise InvalidInputError("history is empty: pass at least the current frame")
        q_now = history[-1][OBS_STATE][0, : self.robot.nq].double().cpu().numpy()
        k = self.n_obs_steps
        frames = [history[0]] * max(0, k - len(history)) + list(history[-k:])
        rows = 1 if self.deterministic else n
        objects = None
        if self.target_first:
            objects = deal_objects(frames[-1][OBS_ENV_STATE][0].cpu().numpy(), rows, rng)
            frames = [target_first_rows(f, objects) for f in frames]
        if self.deterministic:
            nominal = chunk_to_trajectory(self.robot, self.chunks(frames, 1, rng)[0], q_now)
            source = PerturbationSource(_FixedPlan(nominal), self.perturbation)
            cands = source.sample(observation, n, rng)
            if objects is not None:
                cands = [Candidate(c.trajectory, c.family, {**c.info, "object": int(objects[0])}) for c in cands]
            return cands
        chunks = self.chunks(frames, n, rng)  # (n, H, A)
        return [Candidate(chunk_to_trajectory(self.robot, c, q_now), "sampled",
                          {"sample": i} if objects is None else {"sample": i, "object": int(objects[i])})
                for i, c in enumerate(chunks)]

    # ------------------------------------------------------------------ the policy call
    @torch.no_grad()
    def chunks(self, frames: Sequence[dict[str, torch.Tensor]], n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, H, A) un-normalised action chunks for the observation window ``frames`` (oldest first)."""
        seed = int(rng.integers(0, 2**63 - 1))
        return self.chunks_from_noise(frames, n, seed, self.row_noise(n, seed))

    def row_noise(self, n: int, seed: int) -> torch.Tensor | None:
        """A Diffusion policy's initial noise (n, horizon, A), row i from its own generator (seeded from
        ``seed``), so a row does not depend on how many rows are drawn with it; None for other policies."""
        if self.diffusion is None:
            return None
        cfg = self.policy.config
        device = next(self.policy.parameters()).device
        shape = (cfg.horizon, int(cfg.output_features["action"].shape[0]))
        seeds = np.random.default_rng(seed).integers(0, 2**63 - 1, n)
        return torch.stack([torch.randn(shape, generator=torch.Generator(device).manual_seed(int(s)), device=device)
                            for s in seeds])

    @torch.no_grad()
    def chunks_from_noise(self, frames: Sequence[dict[str, torch.Tensor]], n: int, seed: int,
                          noise: torch.Tensor | None) -> np.ndarray:
        """``chunks`` with the torch seed and (for Diffusion) the initial noise (n, horizon, A) given."""
        policy = self.policy
        normed = [self._normalise(f) for f in frames]
        batch = {key: v.expand(n, *v.shape[1:]) for key, v in normed[-1].items()}  # (n, ...): (1, ...) or (n, ...)
        device = next(policy.parameters()).device
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            torch.manual_seed(seed)
            queues = getattr(policy, "_queues", None)
            if isinstance(queues, dict):  # Diffusion-like: the policy stacks its own observation queues
                policy.reset()
                from lerobot.policies.utils import populate_queues  # LeRobot's policy code: imported on use

                for f in normed:
                    step = {key: v.expand(n, *v.shape[1:]) for key, v in f.items()}
                    if self.image_keys and OBS_IMAGES in policy._queues:
                        step[OBS_IMAGES] = torch.stack([step[key] for key in self.image_keys], dim=-4)
                    populate_queues(policy._queues, step, exclude_keys=["action"])
                if self.image_keys:
                    batch[OBS_IMAGES] = torch.stack([batch[key] for key in self.image_keys], dim=-4)
            kwargs = {} if noise is None else {"noise": noise}
            actions = policy.predict_action_chunk(batch, **kwargs)  # (n, H', A), normalised
        if self.chunk_steps:
            actions = actions[:, : self.chunk_steps]
        actions = self.postprocessor(actions)
        return actions.double().cpu().numpy()

    def _normalise(self, frame: dict[str, Any]) -> dict[str, torch.Tensor]:
        out = self.preprocessor(dict(frame))
        return {k: v for k, v in out.items() if k.startswith("observation.") and isinstance(v, torch.Tensor)}
