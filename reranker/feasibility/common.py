"""Rules shared by the batched checker and the reference: both must decide the same way."""

from __future__ import annotations

import numpy as np

from reranker.feasibility.config import FeasibilityConfig
from reranker.feasibility.report import Reason
from reranker.robots import Robot
from reranker.timing import JointLimits, TimingResult, duration_bounds, time_parameterize


def joint_limit_distance(robot: Robot, q: np.ndarray) -> np.ndarray:
    """``min_j min(q_j - lower_j, upper_j - q_j)`` per configuration ``q (..., nq)`` [rad]."""
    return np.minimum(q - robot.q_lower, robot.q_upper - q).min(axis=-1)


def timing_reasons(robot: Robot, path: np.ndarray, config: FeasibilityConfig, exact: bool,
                   bounds: tuple[float, float] | None = None):
    """Timing verdict of ``path (T+1, nq)``: (reasons {Reason: waypoint}, duration or None, bounds).

    The bounds decide when they can (lower > max: too fast; upper <= max: fine); Ruckig runs otherwise,
    or always when ``exact``.
    """
    lim = JointLimits.of(robot)
    lo, hi = (float(x) for x in (duration_bounds(path, lim) if bounds is None else bounds))
    cap = config.max_duration_s
    last = path.shape[0] - 2  # the last waypoint of the trajectory
    if not exact and (cap is None or hi <= cap):
        return {}, None, (lo, hi)
    if not exact and cap is not None and lo > cap:  # cap is not None here: the case above
        return {Reason.TOO_FAST: last}, None, (lo, hi)
    timed = time_parameterize(path, lim, dt=config.timing_dt_s, max_duration=cap)
    reasons = {}
    if timed.result == TimingResult.RUCKIG_ERROR or not timed.limits_ok:
        reasons[Reason.TIMING_FAILED] = last
    elif timed.result == TimingResult.EXCEEDS_MAX_DURATION:
        reasons[Reason.TOO_FAST] = last
    return reasons, timed.duration, (lo, hi)
