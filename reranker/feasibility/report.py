"""What the feasibility filter says about one candidate: a verdict, every reason, the margins.

Every reason is reported for the waypoints that were solved: a path whose IK fails at a waypoint is not
solved past it (``IKConfig.early_exit``), so its reasons are ``ik_failed`` and whatever fails before it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class Reason(Enum):
    """Why a candidate cannot be executed. A candidate may carry several."""

    IK_FAILED = "ik_failed"  # a waypoint has no IK solution within tolerance (out of reach)
    IK_JUMP = "ik_jump"  # consecutive joint configurations jump (an IK branch flip)
    JOINT_LIMIT = "joint_limit"  # the joint path comes closer to a joint limit than the margin
    SELF_COLLISION = "self_collision"  # two robot links (a pair the SRDF keeps) collide
    SCENE_COLLISION = "scene_collision"  # a robot link hits the static scene (table, furniture)
    NEAR_SINGULAR = "near_singular"  # manipulability below the threshold
    TOO_FAST = "too_fast"  # the path cannot be followed within the maximum duration
    TIMING_FAILED = "timing_failed"  # Ruckig failed or the timed path breaks a v/a/j limit


@dataclass(frozen=True)
class Margins:
    """How far the candidate stays from each failure (larger is safer).

    collision_distance: closest robot-robot or robot-scene distance [m] over the waypoints,
        saturated at ``FeasibilityConfig.collision_horizon_m``; negative = penetration.
    joint_limit_distance: smallest ``min(q - q_lower, q_upper - q)`` over the path [rad].
    manipulability: smallest ``sqrt(det(J J^T))`` over the waypoints.
    """

    collision_distance: float
    joint_limit_distance: float
    manipulability: float


@dataclass(frozen=True)
class FeasibilityReport:
    """The verdict on one candidate.

    Attributes:
        feasible: no reason applies.
        reasons: every ``Reason`` that applies, in ``Reason`` order.
        first_failing_waypoint: earliest waypoint any reason points at (None if feasible).
        reason_waypoints: first waypoint per reason.
        q_path: ``(T, nq)`` IK joint path [rad] (the start configuration excluded).
        margins: ``Margins``.
        duration_s: Ruckig duration [s] when it was computed, else None.
        duration_bounds_s: (lower, upper) bounds [s] on the timed duration.
    """

    feasible: bool
    reasons: tuple[Reason, ...]
    first_failing_waypoint: int | None
    reason_waypoints: dict[Reason, int]
    q_path: np.ndarray
    margins: Margins
    duration_s: float | None
    duration_bounds_s: tuple[float, float]
    ik_pos_err: np.ndarray | None = field(repr=False, default=None)  # (T,) [m]
    ik_rot_err: np.ndarray | None = field(repr=False, default=None)  # (T,) [rad]


_REASONS = tuple(Reason)  # in definition order (iterating the Enum class itself is slow: a check makes N reports)


def make_report(reason_waypoints: dict[Reason, int], **fields) -> FeasibilityReport:
    """Build a report whose reasons, order and first failing waypoint follow from ``reason_waypoints``."""
    reasons = tuple(r for r in _REASONS if r in reason_waypoints) if reason_waypoints else ()
    first = min(reason_waypoints.values()) if reason_waypoints else None
    return FeasibilityReport(feasible=not reasons, reasons=reasons, first_failing_waypoint=first,
                             reason_waypoints={r: reason_waypoints[r] for r in reasons}, **fields)


@dataclass(frozen=True)
class PathReport:
    """The verdict on a joint path that is commanded as it stands (a timed plan's samples): every configuration
    and the straight joint segment between consecutive ones (``FeasibilityChecker.check_joint_path``).

    Attributes:
        feasible: no reason applies.
        reasons: ``SELF_COLLISION``, ``SCENE_COLLISION``, ``JOINT_LIMIT`` (outside the URDF limits by more than
            ``Q_LIMIT_TOL_RAD``), in ``Reason`` order.
        reason_samples: first sample per reason (a contact inside a segment at the segment's end sample).
        collision_distance: closest distance [m] over the samples, saturated at the collision horizon.
    """

    feasible: bool
    reasons: tuple[Reason, ...]
    reason_samples: dict[Reason, int]
    collision_distance: float
