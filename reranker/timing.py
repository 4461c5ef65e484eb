"""Jerk-limited time parameterisation of a joint path with Ruckig, state-to-state segments only.

``InputParameter.intermediate_positions`` sends the problem to a cloud API, so it is never used.
The path ``q_0 ... q_{T-1}`` is timed as a chain of ``Ruckig.calculate`` segments, one per
waypoint pair, each ending exactly at the next waypoint with a chosen velocity (acceleration 0):

    c_i     = (q_{i+1} - q_{i-1}) / 2                           path tangent [rad / waypoint]
    sigma_i = kappa * min_j min(v_j, sqrt(a_j * d_ij)) / |c_ij|    d_ij = min(|dq_{i-1,j}|, |dq_{i,j}|)
    v_i     = sigma_i c_i       (v_0 = v_{T-1} = 0: start and end at rest)

so a waypoint is crossed along the path tangent, no faster than a fraction ``kappa`` of the
velocity limit and of the speed from which the joint can stop within its neighbouring
segment. The sampled trajectory is compared with the geometric (joint-linear) path; if it strays
more than ``max_deviation_rad`` or is slower than stopping at every waypoint, ``kappa`` is halved,
down to ``kappa = 0``: rest-to-rest segments timed as one Ruckig DoF along the straight joint-space
segment ``q = q_i + u s`` (``u = dq_i / |dq_i|``, limits ``min_j v_j / |u_j|`` etc.), which follow the
geometric path exactly and last ``duration_bounds``' upper bound (so the result never exceeds it).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory

from reranker.errors import InvalidInputError

LIMIT_TOL = 1e-6  # relative tolerance on sampled limits (Ruckig's own numerics)
KAPPA_TRIES = (0.7, 0.35, 0.0)  # blending factors tried in turn; 0 = rest-to-rest


class TimingResult(IntEnum):
    OK = 0
    EXCEEDS_MAX_DURATION = 1  # the timed path lasts longer than max_duration
    RUCKIG_ERROR = 2  # Ruckig returned an error for a segment


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits ``(nq,)``: velocity [rad/s], acceleration [rad/s^2], jerk [rad/s^3]."""

    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray

    @classmethod
    def of(cls, robot_or_limits) -> JointLimits:
        if isinstance(robot_or_limits, JointLimits):
            return robot_or_limits
        return cls(robot_or_limits.v_max, robot_or_limits.a_max, robot_or_limits.j_max)


@dataclass(frozen=True)
class TimedPath:
    """A timed joint path sampled every ``dt``.

    Attributes:
        t: ``(K,)`` sample times [s], 0 ... duration; q, qd, qdd: ``(K, nq)`` [rad, rad/s, rad/s^2].
        waypoint_times: ``(T,)`` time [s] at which each waypoint is crossed.
        duration: [s]; result: ``TimingResult``; limits_ok: every sampled limit holds.
        max_path_deviation: largest distance [rad] (2-norm) of a sample from its joint-linear segment.
        kappa: the blending factor used (0 = rest-to-rest).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    waypoint_times: np.ndarray
    duration: float
    result: TimingResult
    limits_ok: bool
    max_path_deviation: float
    kappa: float


def rest_to_rest_duration(dq: np.ndarray, v_max, a_max, j_max) -> np.ndarray:
    """Time-optimal jerk-limited rest-to-rest time [s] for distances ``|dq| (..., nq)``, per joint.

    With ``Ta(v) = v / a + a / j`` if ``v >= a^2 / j`` else ``2 sqrt(v / j)`` (time to reach v):
    ``tau = |dq| / v + Ta(v)`` when ``|dq| >= v Ta(v)`` (cruise), else ``2 Ta(vp)`` with the peak
    velocity ``vp`` solving ``|dq| = vp Ta(vp)``.
    """
    d = np.abs(np.asarray(dq, dtype=np.float64))
    v, a, j = (np.asarray(x, dtype=np.float64) for x in (v_max, a_max, j_max))
    Ta_v = np.where(v >= a * a / j, v / a + a / j, 2.0 * np.sqrt(v / j))
    cruise = d >= v * Ta_v
    # peak below v: with the acceleration plateau, vp^2 / a + vp a / j = d
    vp_a = 0.5 * (-a * a / j + np.sqrt((a * a / j) ** 2 + 4.0 * d * a))
    tau_a = 2.0 * (vp_a / a + a / j)
    tau_j = 4.0 * np.cbrt(d / (2.0 * j))  # no plateau: d = 2 vp^1.5 / sqrt(j)
    tau_peak = np.where(vp_a >= a * a / j, tau_a, tau_j)
    return np.where(cruise, d / v + Ta_v, tau_peak)


def duration_bounds(q_path: np.ndarray, limits: JointLimits) -> tuple[np.ndarray, np.ndarray]:
    """Bounds [s] on ``time_parameterize(q_path).duration`` for ``q_path (..., T, nq)``.

    lower = ``max_j tau_j(sum_i |dq_ij|)`` (each joint must cover its total variation from rest to rest;
    tau is subadditive); upper = ``sum_i tau(L_i; min_j v_j / |u_ij|, ...)`` (stopping at every waypoint,
    straight segments of length ``L_i = |dq_i|`` along ``u_i = dq_i / L_i``).
    """
    dq = np.diff(q_path, axis=-2)  # (..., T-1, nq)
    lower = rest_to_rest_duration(np.abs(dq).sum(axis=-2), limits.v_max, limits.a_max, limits.j_max).max(axis=-1)
    L, (v, a, j) = _segment_limits(dq, limits)
    upper = rest_to_rest_duration(L, v, a, j).sum(axis=-1)
    return lower, upper


def _segment_limits(dq: np.ndarray, limits: JointLimits):
    """Length ``L = |dq|`` (..., S) and the limits of the path coordinate s along ``u = dq / L``."""
    L = np.linalg.norm(dq, axis=-1)
    u = np.abs(dq) / np.maximum(L, 1e-300)[..., None]
    scaled = [np.min(np.where(u > 0, lim / np.maximum(u, 1e-300), np.inf), axis=-1)
              for lim in (limits.v_max, limits.a_max, limits.j_max)]
    return L, [np.where(np.isfinite(x), x, 1.0) for x in scaled]


def _waypoint_velocities(q: np.ndarray, lim: JointLimits, kappa: float) -> np.ndarray:
    """``v_i = sigma_i c_i`` of the module docstring, ``(T, nq)`` [rad/s]."""
    v = np.zeros_like(q)
    if kappa == 0.0 or len(q) < 3:
        return v
    dq = np.diff(q, axis=0)  # (T-1, nq)
    c = 0.5 * (dq[1:] + dq[:-1])  # (T-2, nq) tangent at interior waypoints
    d = np.minimum(np.abs(dq[1:]), np.abs(dq[:-1]))  # (T-2, nq)
    cap = np.minimum(lim.v_max, np.sqrt(lim.a_max * d))  # (T-2, nq) [rad/s]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(np.abs(c) > 1e-12, cap / np.abs(c), np.inf)
    sigma = kappa * ratio.min(axis=1)  # (T-2,) [1/s]
    sigma = np.where(np.isfinite(sigma), sigma, 0.0)
    v[1:-1] = sigma[:, None] * c
    return v


class _StraightSegment:
    """A rest-to-rest segment ``q = q_a + u s(t)`` with ``s`` timed by a 1-DoF Ruckig trajectory."""

    def __init__(self, q_a: np.ndarray, dq: np.ndarray, lim: JointLimits) -> None:
        L, (v, a, j) = _segment_limits(dq, lim)
        self.q_a, self.u = q_a, dq / max(float(L), 1e-300)
        otg, inp, self.traj = Ruckig(1), InputParameter(1), Trajectory(1)
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [float(v)], [float(a)], [float(j)]
        inp.current_position, inp.target_position = [0.0], [float(L)]
        self.result = otg.calculate(inp, self.traj)
        self.duration = self.traj.duration

    def at_time(self, t: float):
        s, sd, sdd = (x[0] for x in self.traj.at_time(t))
        return self.q_a + self.u * s, self.u * sd, self.u * sdd

    def at_times(self, times: list[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``at_time`` at every time of ``times``: q, qd, qdd ``(K, nq)`` (the same numbers, one Ruckig call a time)."""
        s = np.array([self.traj.at_time(t) for t in times])[:, :, 0]  # (K, 3): s, sd, sdd
        return self.q_a + self.u * s[:, :1], self.u * s[:, 1:2], self.u * s[:, 2:]


def _at_times(segment, times: list[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples ``(K, nq)`` of a chain segment (a ``_StraightSegment`` or an n-DoF Ruckig ``Trajectory``)."""
    if isinstance(segment, _StraightSegment):
        return segment.at_times(times)
    r = np.array([segment.at_time(t) for t in times])  # (K, 3, nq)
    return r[:, 0], r[:, 1], r[:, 2]


def _chain(q: np.ndarray, v: np.ndarray, lim: JointLimits):
    """Ruckig segment per waypoint pair; return (segment Trajectory list, Result)."""
    n = q.shape[1]
    if not np.any(v):
        segments = [_StraightSegment(q[i], q[i + 1] - q[i], lim) for i in range(len(q) - 1)]
        bad = [s.result for s in segments if s.result not in (Result.Working, Result.Finished)]
        return segments, (bad[0] if bad else Result.Finished)
    otg, inp = Ruckig(n), InputParameter(n)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = lim.v_max.tolist(), lim.a_max.tolist(), lim.j_max.tolist()
    zero = [0.0] * n
    inp.current_acceleration = zero
    inp.target_acceleration = zero
    ql, vl = q.tolist(), v.tolist()
    segments = []
    for i in range(len(q) - 1):
        inp.current_position, inp.current_velocity = ql[i], vl[i]
        inp.target_position, inp.target_velocity = ql[i + 1], vl[i + 1]
        traj = Trajectory(n)
        res = otg.calculate(inp, traj)
        if res not in (Result.Working, Result.Finished):
            return segments, res
        segments.append(traj)
    return segments, Result.Finished


def _sample(q: np.ndarray, segments, dt: float):
    """Samples every ``dt`` of the chain ``segments`` through ``q``: t, Q, QD, QDD, the waypoint times and the
    largest distance of a sample from its chord."""
    return _sample_one(q, segments[0], dt) if len(segments) == 1 else _sample_chain(q, segments, dt)


def _sample_chain(q: np.ndarray, segments, dt: float):
    durations = np.array([s.duration for s in segments])
    starts = np.concatenate([[0.0], np.cumsum(durations)])  # (T,)
    total = float(starts[-1])
    t: np.ndarray = np.arange(0.0, total, dt)
    if len(t) == 0 or total - t[-1] > 1e-9:
        t = np.append(t, total)
    seg = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(segments) - 1)
    Q, QD, QDD = (np.empty((len(t), q.shape[1])) for _ in range(3))
    local = np.minimum(t - starts[seg], durations[seg])  # time into each sample's segment
    bounds = np.searchsorted(seg, np.arange(len(segments) + 1))  # seg is sorted: one slice per segment
    for i in np.flatnonzero(np.diff(bounds)):
        a, b = bounds[i], bounds[i + 1]
        Q[a:b], QD[a:b], QDD[a:b] = _at_times(segments[i], local[a:b].tolist())
    # distance of each sample from its chord q_i -> q_{i+1}
    a, b = q[seg], q[seg + 1]
    ab = b - a
    s = np.clip(np.sum((Q - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-18), 0.0, 1.0)
    dev = float(np.linalg.norm(Q - (a + s[:, None] * ab), axis=1).max())
    return t, Q, QD, QDD, starts, dev


def _sample_one(q: np.ndarray, segment, dt: float):
    """``_sample`` of a one-segment chain (a two-waypoint path), the same numbers without the segment lookup."""
    total = float(segment.duration)
    t: np.ndarray = np.arange(0.0, total, dt)
    if len(t) == 0 or total - t[-1] > 1e-9:
        t = np.append(t, total)
    Q, QD, QDD = _at_times(segment, np.minimum(t, total).tolist())
    a, ab = q[0], q[1] - q[0]
    s = np.clip(np.sum((Q - a) * ab, axis=1) / np.maximum(np.sum(ab * ab), 1e-18), 0.0, 1.0)
    dev = float(np.linalg.norm(Q - (a + s[:, None] * ab), axis=1).max())
    return t, Q, QD, QDD, np.array([0.0, total]), dev


def _limits_ok(t, qd, qdd, lim: JointLimits) -> bool:
    tol = 1.0 + LIMIT_TOL
    ok = np.all(np.abs(qd) <= lim.v_max * tol + 1e-9) and np.all(np.abs(qdd) <= lim.a_max * tol + 1e-9)
    if len(t) > 1:  # mean-value theorem: |d qdd / dt| over a sample interval <= max |jerk|
        jerk = np.abs(np.diff(qdd, axis=0)) / np.maximum(np.diff(t), 1e-12)[:, None]
        ok = ok and np.all(jerk <= lim.j_max * tol + 1e-6)
    return bool(ok)


def time_parameterize(q_path: np.ndarray, robot_or_limits, *, dt: float, max_duration: float | None = None,
                      max_deviation_rad: float = 0.02) -> TimedPath:
    """Time ``q_path (T, nq)`` [rad] within the robot's v/a/j limits; sample every ``dt`` [s].

    ``max_deviation_rad``: the largest distance [rad] (2-norm) a sample may stray from its joint-linear segment;
    0 times the straight segments from rest to rest (on the path exactly, as long as ``duration_bounds``' upper
    bound).

    Raises:
        InvalidInputError: ``q_path`` not ``(T >= 2, nq)`` finite, limits of another size, ``dt <= 0``.
    """
    lim = JointLimits.of(robot_or_limits)
    q = np.asarray(q_path, dtype=np.float64)
    if q.ndim != 2 or q.shape[0] < 2 or q.shape[1] != len(lim.v_max):
        raise InvalidInputError(f"q_path must have shape (T >= 2, {len(lim.v_max)}); got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InvalidInputError("q_path has non-finite values")
    if not dt > 0:
        raise InvalidInputError(f"dt must be positive [s]; got {dt}")
    if not max_deviation_rad >= 0:
        raise InvalidInputError(f"max_deviation_rad must be >= 0 [rad]; got {max_deviation_rad}")
    upper = None  # duration_bounds' upper bound, needed by a blended try only (not by a two-waypoint path)
    for kappa in KAPPA_TRIES if max_deviation_rad > 0 else (0.0,):
        v = _waypoint_velocities(q, lim, kappa)
        if kappa > 0.0 and not np.any(v):  # nothing to blend (two waypoints, or every tangent zero): rest to rest
            continue
        segments, res = _chain(q, v, lim)
        if res != Result.Finished:
            if kappa == 0.0:
                empty = np.zeros((0, q.shape[1]))
                return TimedPath(np.zeros(0), empty, empty, empty, np.zeros(len(q)), float("nan"),
                                 TimingResult.RUCKIG_ERROR, False, float("nan"), kappa)
            continue
        duration = float(sum(s.duration for s in segments))
        if kappa > 0.0:
            if upper is None:
                upper = float(duration_bounds(q, lim)[1])
            if duration > upper:
                continue
        t, Q, QD, QDD, starts, dev = _sample(q, segments, dt)
        if kappa > 0.0 and dev > max_deviation_rad:
            continue
        break
    result = TimingResult.OK if max_duration is None or duration <= max_duration else TimingResult.EXCEEDS_MAX_DURATION
    return TimedPath(t, Q, QD, QDD, starts, duration, result, _limits_ok(t, QD, QDD, lim), dev, kappa)
