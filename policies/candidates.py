"""Candidate sources: what proposes the N planned trajectories that the reranker chooses from.

One small interface, ``CandidateSource.sample(observation, n, rng) -> list[Candidate]``:

- ``observation`` (``Observation``): the pre-manipulation egocentric image (uint8 HWC), the robot
  state (7 joints [rad] + gripper in [0, 1]), the instruction, and, for simulator-backed sources
  only, the privileged env handle (``env``; a real policy ignores it);
- ``n`` >= 1 candidates; ``rng`` an explicit ``np.random.Generator`` (no global randomness, so the
  same generator state gives the same candidates);
- each ``Candidate`` holds a (T, 8) trajectory (``reranker.trajectory``) and the ``family`` that
  produced it (``"nominal"``, ``"perturbed"``, or one of the VLA-like sampler's failure families).

A deterministic policy that returns one plan (``PlanSource.plan(observation, rng) -> (T, 8)``) becomes
a candidate source through ``PerturbationSource`` (RoboMonkey-style Gaussian perturbation around the
plan). The VLA-like sampler with named failure families lives in ``policies.vla_sampler``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from reranker.errors import InvalidInputError
from reranker.trajectory import GRIPPER, POS, QUAT, validate_trajectory


@dataclass(frozen=True)
class Observation:
    """What a candidate source sees before manipulation."""

    image: np.ndarray  # (H, W, 3) uint8, egocentric
    state: np.ndarray  # (8,) 7 joint positions [rad] + gripper closedness in [0, 1] (0 open, 1 closed)
    instruction: str
    env: Any = None  # privileged simulator handle (TabletopEnv) for simulator-backed sources; None for real data

    @classmethod
    def from_env(cls, env, image: np.ndarray | None = None) -> Observation:
        """The observation of a ``TabletopEnv`` now (renders the head camera unless ``image`` is given)."""
        u = env.unwrapped
        img = u.egocentric_image() if image is None else image
        state = np.append(u.joint_positions(), np.clip(u.gripper_closedness(), 0.0, 1.0))
        return cls(img, state, u.current_task.instruction, u)


@dataclass(frozen=True)
class Candidate:
    trajectory: np.ndarray  # (T, 8)
    family: str
    info: dict = field(default_factory=dict)  # family-specific parameters (offsets [m], angles [rad], ...)


class CandidateSource(Protocol):
    def sample(self, observation: Observation, n: int, rng: np.random.Generator) -> list[Candidate]: ...


class PlanSource(Protocol):
    """A policy that proposes one plan per observation (deterministic or not)."""

    def plan(self, observation: Observation, rng: np.random.Generator) -> np.ndarray: ...


def check_n(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InvalidInputError(f"the number of candidates n must be an integer >= 1; got {n!r}")
    return int(n)


# --- smooth perturbations ------------------------------------------------------------------------------


def smooth_noise(rng: np.random.Generator, T: int, dims: int, sigma: float | np.ndarray,
                 n_knots: int = 6) -> np.ndarray:
    """Smooth random offsets (T, dims): Gaussian values at ``n_knots`` knots, joined by a Gaussian RBF.

    Each output is a weighted mean of knot values v_k ~ N(0, sigma^2) with weights exp(-(s - s_k)^2 / 2w^2),
    s = t / (T - 1), w = 1 / n_knots, renormalised to keep the marginal std ~ sigma. An envelope
    rising from 0 over the first 10% keeps waypoint 0 (where the robot is) in place.
    """
    s = np.linspace(0.0, 1.0, T)  # (T,)
    knots = np.linspace(0.0, 1.0, n_knots)  # (K,)
    w = np.exp(-0.5 * ((s[:, None] - knots[None]) * n_knots) ** 2)  # (T, K)
    w /= np.linalg.norm(w, axis=1, keepdims=True)  # unit norm rows: each row of w @ v has std sigma
    v = rng.normal(0.0, 1.0, (n_knots, dims)) * np.asarray(sigma, dtype=float)  # (K, dims)
    envelope = np.clip(s / 0.1, 0.0, 1.0)  # (T,)
    return envelope[:, None] * (w @ v)  # (T, dims)


def rotate_waypoints(x: np.ndarray, rotvec_world: np.ndarray | None = None, rotvec_local: np.ndarray
                     | None = None) -> np.ndarray:
    """Apply per-waypoint rotations (T, 3) [rad]: R' = exp(world) R exp(local); returns a new (T, 8) array."""
    out = x.copy()
    R = Rotation.from_quat(x[:, QUAT])  # scipy's order (x, y, z, w) = the trajectory's
    if rotvec_world is not None:
        R = Rotation.from_rotvec(rotvec_world) * R
    if rotvec_local is not None:
        R = R * Rotation.from_rotvec(rotvec_local)
    out[:, QUAT] = R.as_quat()
    return out


def gaussian_filter_1d(x: np.ndarray, sigma_waypoints: float) -> np.ndarray:
    """Smooth (T, d) along time with a Gaussian of ``sigma_waypoints`` (edges padded by replication)."""
    if sigma_waypoints <= 0:
        return x
    r = int(np.ceil(3 * sigma_waypoints))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_waypoints) ** 2)
    k /= k.sum()
    xp = np.pad(x, ((r, r), (0, 0)), mode="edge")
    return np.stack([np.convolve(xp[:, j], k, mode="valid") for j in range(x.shape[1])], axis=1)


# --- RoboMonkey-style perturbation of a single plan ------------------------------------------------------


@dataclass(frozen=True)
class PerturbationConfig:
    """Gaussian perturbation around a nominal plan (RoboMonkey, Kwok et al. 2025: sample around the
    policy's action with Gaussian noise, then let a verifier pick).

    Per waypoint: position += N(0, pos_sigma_m^2) per axis, orientation *= exp(N(0, rot_sigma_rad^2) per
    axis, in the world frame); the noise is then smoothed along time with a Gaussian of
    ``smooth_waypoints`` (0 = i.i.d. per waypoint, jagged) and faded in over the first waypoints, so
    waypoint 0 stays where the robot is. The gripper command is kept.
    """

    pos_sigma_m: float = 0.01  # [m]
    rot_sigma_rad: float = 0.05  # [rad]
    smooth_waypoints: float = 3.0  # std of the temporal smoothing kernel [waypoints]
    include_nominal: bool = True  # candidate 0 is the unperturbed plan

    def __post_init__(self):
        for key in ("pos_sigma_m", "rot_sigma_rad", "smooth_waypoints"):
            v = getattr(self, key)
            if not np.isfinite(v) or v < 0:
                raise InvalidInputError(f"PerturbationConfig.{key} must be a finite number >= 0; got {v!r}")


def perturb_plan(x: np.ndarray, rng: np.random.Generator, cfg: PerturbationConfig) -> np.ndarray:
    """One Gaussian perturbation of the (T, 8) plan ``x`` (see ``PerturbationConfig``)."""
    T = len(x)
    dp = gaussian_filter_1d(rng.normal(0.0, cfg.pos_sigma_m, (T, 3)), cfg.smooth_waypoints)  # (T, 3) [m]
    dr = gaussian_filter_1d(rng.normal(0.0, cfg.rot_sigma_rad, (T, 3)), cfg.smooth_waypoints)  # (T, 3) [rad]
    if cfg.smooth_waypoints > 0:  # smoothing shrinks the std by ~ (2 sqrt(pi) sigma)^-1/2: restore the scale
        gain = np.sqrt(2.0 * np.sqrt(np.pi) * cfg.smooth_waypoints)
        dp, dr = dp * gain, dr * gain
    fade = np.clip(np.arange(T) / max(1.0, 3.0 * cfg.smooth_waypoints), 0.0, 1.0)[:, None]  # (T, 1)
    out = rotate_waypoints(x, rotvec_world=fade * dr)
    out[:, POS] += fade * dp
    out[:, GRIPPER] = x[:, GRIPPER]
    return out


class PerturbationSource:
    """Turns a one-plan policy into a ``CandidateSource``: N Gaussian perturbations around its plan."""

    def __init__(self, source: PlanSource, config: PerturbationConfig = PerturbationConfig()):
        self.source = source
        self.config = config

    def sample(self, observation: Observation, n: int, rng: np.random.Generator) -> list[Candidate]:
        n = check_n(n)
        nominal = validate_trajectory(self.source.plan(observation, rng), name="nominal plan")
        out = []
        for i in range(n):
            if i == 0 and self.config.include_nominal:
                out.append(Candidate(nominal.copy(), "nominal"))
            else:
                out.append(Candidate(validate_trajectory(perturb_plan(nominal, rng, self.config)), "perturbed"))
        return out


class ExpertPlanSource:
    """The scripted expert (privileged state) as a ``PlanSource``: needs ``observation.env``."""

    def __init__(self, expert=None):
        # the expert is imported on use: it brings MuJoCo and Pinocchio, and the LeRobot plugin imports this
        # module (tests/test_architecture.py)
        from policies.scripted_expert import ScriptedExpert

        self.expert = expert or ScriptedExpert()

    def plan(self, observation: Observation, rng: np.random.Generator) -> np.ndarray:
        if observation.env is None:
            raise InvalidInputError("ExpertPlanSource needs observation.env (a TabletopEnv); got None")
        return self.expert.plan(observation.env).data.copy()
