"""The planned end-effector trajectory: one array type used everywhere.

A trajectory is a float array of shape ``(T, 8)``; row ``t`` is waypoint ``t``:

====== =========================== ==========================================
column meaning                     convention
====== =========================== ==========================================
0:3    ``p_base_ee`` (x, y, z) [m]  hand frame origin in the robot *base* frame
3:7    ``quat_base_ee``             unit quaternion (qx, qy, qz, qw), scalar last,
                                    as Pinocchio's ``SE3ToXYZQUAT`` writes it;
                                    rotation of the hand frame in the base frame
7      gripper command in [0, 1]    0 = fully open, 1 = fully closed (RT-1's
                                    "closedness")
====== =========================== ==========================================

The hand frame is the robot's end-effector frame (``panda_hand_tcp`` for the Panda:
the point between the fingertips, z pointing out of the hand). Waypoints are
geometric: they carry no timing; the executor time-parameterises them with Ruckig.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reranker.errors import InvalidTrajectoryError
from reranker.inputs import real_array, to_numpy

J = 8  # dimensions per waypoint
POS = slice(0, 3)
QUAT = slice(3, 7)
GRIPPER = 7
UNIT_QUAT_TOL = 1e-3  # |‖q‖ - 1| above this is rejected, below it is renormalised
MAX_WAYPOINTS = 4096  # per trajectory
# Supported batch sizes (``as_batch``: the checker, the scorer and ``select``): every stage's cost is linear
# in the total number of waypoints, or bounded by these (benchmarks/results/robustness.md measures the
# largest batch: memory and time of a decision).
MAX_CANDIDATES = 256  # N
MAX_BATCH_WAYPOINTS = 65_536  # sum of T over the batch: 256 x 256, or 16 x 4096
MAX_POSITION_M = 10.0  # [m] |x|, |y|, |z| above this cannot be a position in a robot's base frame


def validate_trajectory(x: np.ndarray, *, name: str = "trajectory") -> np.ndarray:
    """Check a ``(T, 8)`` trajectory and return it as float64 with renormalised quaternions.

    Raises:
        InvalidTrajectoryError: wrong type, shape or dtype (strings, complex, booleans...), non-finite
            values, a position beyond ``MAX_POSITION_M`` (millimetres?), a quaternion that is not unit
            within ``UNIT_QUAT_TOL``, or a gripper command outside [0, 1].
    """
    arr = real_array(x, name=name, expect=f"a numeric array of shape (T, {J})", error=InvalidTrajectoryError)
    if arr.ndim != 2 or arr.shape[1] != J:
        raise InvalidTrajectoryError(
            f"{name} must have shape (T, {J}) = (x, y, z, qx, qy, qz, qw, gripper) per row; got {arr.shape}"
        )
    T = arr.shape[0]
    if T < 2 or T > MAX_WAYPOINTS:
        raise InvalidTrajectoryError(f"{name} must have 2 <= T <= {MAX_WAYPOINTS} waypoints; got T={T}")
    bad = ~np.isfinite(arr)
    if bad.any():
        t, j = np.argwhere(bad)[0]
        raise InvalidTrajectoryError(f"{name} has non-finite value {arr[t, j]} at waypoint {t}, column {j}")
    far = np.abs(arr[:, POS]) > MAX_POSITION_M
    if far.any():
        t, j = np.argwhere(far)[0]
        raise InvalidTrajectoryError(
            f"{name} position at waypoint {t}, column {j} is {arr[t, j]:.6g}; positions are metres in the robot "
            f"base frame, within +-{MAX_POSITION_M} m{_unit_hint(arr[t, j])}")
    norms = np.linalg.norm(arr[:, QUAT], axis=1)
    off = np.abs(norms - 1.0) > UNIT_QUAT_TOL
    if off.any():
        t = int(np.argmax(off))
        raise InvalidTrajectoryError(
            f"{name} quaternion at waypoint {t} has norm {norms[t]:.6f}; columns 3:7 must be a unit "
            f"quaternion (qx, qy, qz, qw) within {UNIT_QUAT_TOL}"
        )
    g = arr[:, GRIPPER]
    out_of_range = (g < 0.0) | (g > 1.0)
    if out_of_range.any():
        t = int(np.argmax(out_of_range))
        raise InvalidTrajectoryError(
            f"{name} gripper command at waypoint {t} is {g[t]}; it must lie in [0, 1] (0 open, 1 closed)"
        )
    arr = arr.copy()
    arr[:, QUAT] /= norms[:, None]
    return arr


@dataclass(frozen=True)
class EETrajectory:
    """A validated planned end-effector trajectory, ``data`` of shape ``(T, 8)`` (see module doc)."""

    data: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "data", validate_trajectory(self.data))
        self.data.setflags(write=False)

    @classmethod
    def from_parts(cls, p_base_ee: np.ndarray, quat_base_ee: np.ndarray, gripper: np.ndarray) -> EETrajectory:
        """Build from positions ``(T, 3)`` [m], quaternions ``(T, 4)`` (qx, qy, qz, qw) and gripper ``(T,)``."""
        p = np.asarray(p_base_ee, dtype=np.float64)
        q = np.asarray(quat_base_ee, dtype=np.float64)
        g = np.asarray(gripper, dtype=np.float64).reshape(-1, 1)
        if p.ndim != 2 or p.shape[1] != 3 or q.shape != (p.shape[0], 4) or g.shape[0] != p.shape[0]:
            raise InvalidTrajectoryError(
                f"parts must be positions (T, 3), quaternions (T, 4), gripper (T,); got "
                f"{p.shape}, {q.shape}, {g.shape[:1]}"
            )
        return cls(np.concatenate([p, q, g], axis=1))

    def __len__(self) -> int:
        return self.data.shape[0]

    @property
    def positions(self) -> np.ndarray:  # (T, 3) [m]
        return self.data[:, POS]

    @property
    def quaternions(self) -> np.ndarray:  # (T, 4) (qx, qy, qz, qw)
        return self.data[:, QUAT]

    @property
    def gripper(self) -> np.ndarray:  # (T,) in [0, 1]
        return self.data[:, GRIPPER]


def _unit_hint(v: float) -> str:
    return " (millimetres? divide by 1000)" if 10.0 < abs(v) < 1e4 else ""


def unwrap(c):
    """A trajectory from what a source returns: an ``EETrajectory``'s ``data``, a candidate's ``trajectory``
    (``policies.candidates.Candidate`` or any object holding one), a torch tensor as numpy; else ``c``."""
    if isinstance(c, EETrajectory):
        return c.data
    inner = getattr(c, "trajectory", None)
    if inner is not None and not isinstance(c, (np.ndarray, list, tuple)):
        return inner.data if isinstance(inner, EETrajectory) else to_numpy(inner)
    return to_numpy(c)


def _len(c) -> int:
    """Waypoints of a would-be trajectory, for the size check before any conversion (0 if unsized)."""
    if isinstance(c, (str, bytes, dict)):
        return 0
    try:
        return len(c)
    except TypeError:
        return 0


def check_batch_size(n: int, total_waypoints: int, *, name: str = "candidates") -> None:
    """Refuse batches beyond the supported ranges ``MAX_CANDIDATES`` and ``MAX_BATCH_WAYPOINTS``."""
    if n > MAX_CANDIDATES:
        raise InvalidTrajectoryError(f"{name} has N = {n} trajectories; at most {MAX_CANDIDATES} are supported "
                                     "(split the batch, or subsample it)")
    if total_waypoints > MAX_BATCH_WAYPOINTS:
        raise InvalidTrajectoryError(
            f"{name} has {total_waypoints} waypoints in all (N x T); at most {MAX_BATCH_WAYPOINTS} are supported "
            f"(e.g. 256 x 256 or 16 x 4096; resample long trajectories with reranker.trajectory.resample)")


def as_batch(candidates, *, name: str = "candidates") -> list[np.ndarray]:
    """Validate a non-empty sequence of trajectories (arrays, ``EETrajectory``, ``Candidate`` objects, torch
    tensors) or a ``(N, T, 8)`` array, within the supported batch sizes (``check_batch_size``)."""
    candidates = to_numpy(candidates)
    X = valid_stack(candidates)  # the common case, all checks vectorised (the same arrays, tests/test_trajectory.py)
    if X is not None:
        return list(X)
    if isinstance(candidates, np.ndarray) and candidates.ndim == 3:
        check_batch_size(candidates.shape[0], candidates.shape[0] * candidates.shape[1], name=name)
        candidates = list(candidates)
    if isinstance(candidates, (EETrajectory, np.ndarray, str, bytes, dict)) or candidates is None or \
            not hasattr(candidates, "__len__") or hasattr(candidates, "trajectory"):
        raise InvalidTrajectoryError(
            f"{name} must be a sequence of (T, {J}) trajectories or an (N, T, {J}) array; got "
            f"{type(candidates).__name__}"
            + (f" of shape {candidates.shape}" if isinstance(candidates, np.ndarray) else "")
            + (" (one candidate: pass [candidate])" if hasattr(candidates, "trajectory") or
               (isinstance(candidates, np.ndarray) and candidates.ndim == 2) else "")
        )
    items = [unwrap(c) for c in candidates]
    check_batch_size(len(items), sum(_len(c) for c in items), name=name)
    out = []
    for i, (c, raw) in enumerate(zip(items, candidates, strict=True)):
        sub = f"{name}[{i}]" + (".trajectory" if c is not raw and hasattr(raw, "trajectory") else "")
        out.append(c if isinstance(raw, EETrajectory) else validate_trajectory(c, name=sub))
    if not out:
        raise InvalidTrajectoryError(f"{name} is empty; pass at least one (T, {J}) trajectory")
    return out


def valid_stack(candidates) -> np.ndarray | None:
    """``as_batch`` for the common case, vectorised: an ``(N, T, 8)`` array or a sequence of equal-shape
    ``(T, 8)`` arrays that passes every check of ``validate_trajectory`` comes back as one float64
    ``(N, T, 8)`` array with renormalised quaternions; anything else (or any failure) gives None, and
    ``as_batch`` then validates it one trajectory at a time (and raises its errors)."""
    candidates = to_numpy(candidates)
    if isinstance(candidates, (list, tuple)):
        candidates = [unwrap(c) for c in candidates]
    arr: np.ndarray | list[np.ndarray] | tuple[np.ndarray, ...]  # (N, T, 8) or N arrays (T, 8)
    if isinstance(candidates, np.ndarray):
        if candidates.ndim != 3 or candidates.dtype.kind not in "iuf":
            return None
        arr = candidates
    elif isinstance(candidates, (list, tuple)) and candidates and all(isinstance(c, np.ndarray) for c in candidates):
        if len({c.shape for c in candidates}) != 1 or any(c.dtype.kind not in "iuf" for c in candidates):
            return None
        arr = candidates
    else:
        return None
    shape = np.shape(arr)
    if len(shape) != 3 or shape[0] > MAX_CANDIDATES or shape[0] * shape[1] > MAX_BATCH_WAYPOINTS:
        return None
    try:
        X = np.array(arr, dtype=np.float64)  # a copy
    except (TypeError, ValueError):
        return None
    if X.ndim != 3 or X.shape[0] < 1 or X.shape[2] != J or not 2 <= X.shape[1] <= MAX_WAYPOINTS:
        return None
    if not np.isfinite(X).all() or (np.abs(X[..., POS]) > MAX_POSITION_M).any():
        return None
    norms = np.linalg.norm(X[..., QUAT], axis=-1)  # (N, T)
    g = X[..., GRIPPER]
    if (np.abs(norms - 1.0) > UNIT_QUAT_TOL).any() or (g < 0.0).any() or (g > 1.0).any():
        return None
    X[..., QUAT] /= norms[..., None]
    return X


def resample(trajectory, T: int) -> np.ndarray:
    """``trajectory`` (T0, 8) re-sampled to exactly ``T`` waypoints at uniform steps of its index.

    Positions are interpolated linearly, orientations by spherical linear interpolation (slerp) between
    neighbouring waypoints, and the gripper command takes the value of the nearest original waypoint,
    so an open/close switch stays a switch instead of becoming a half-closed ramp. The first and last
    waypoints are kept exactly. Useful to give every candidate the same horizon (a VLA's chunk length).
    """
    # scipy is imported on use: `import reranker` loads this module, and scipy.spatial is slow to import
    from scipy.spatial.transform import Rotation, Slerp

    x = trajectory.data if isinstance(trajectory, EETrajectory) else validate_trajectory(trajectory)
    if isinstance(T, bool) or not isinstance(T, (int, np.integer)) or not 2 <= T <= MAX_WAYPOINTS:
        raise InvalidTrajectoryError(f"resample: T must be an integer in [2, {MAX_WAYPOINTS}]; got {T!r}")
    T0 = len(x)
    if T0 == 1:
        return np.repeat(x, T, axis=0)
    s = np.linspace(0.0, T0 - 1, T)
    out = np.empty((T, J))
    out[:, POS], out[:, GRIPPER] = resample_position_gripper(x, T)
    out[:, QUAT] = Slerp(np.arange(T0), Rotation.from_quat(x[:, QUAT]))(s).as_quat()  # (qx, qy, qz, qw), scalar last
    out[[0, -1]] = x[[0, -1]]
    return out


def resample_position_gripper(x: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
    """The position (T, 3) and gripper (T,) columns of ``resample(x, T)`` for an already validated ``x``,
    without the orientation (slerp is most of ``resample``'s cost). ``x`` may also be a stack (N, T0, 8) of
    trajectories of one length: then (N, T, 3) and (N, T), computed at once."""
    T0 = x.shape[-2]
    if T0 == 1:
        return np.repeat(x[..., POS], T, axis=-2), np.repeat(x[..., GRIPPER], T, axis=-1)
    s = np.linspace(0.0, T0 - 1, T)
    i0 = np.minimum(np.floor(s).astype(int), T0 - 2)  # the waypoint before each sample (np.interp's segment)
    f = (s - i0)[:, None]
    pos = x[..., i0, POS] * (1.0 - f) + x[..., i0 + 1, POS] * f
    return pos, x[..., np.rint(s).astype(int), GRIPPER]
