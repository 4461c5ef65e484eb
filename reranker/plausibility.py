"""Cheap plausibility checks of a batch of candidates: hints for inputs that follow another convention.

Validation (``reranker.trajectory``) refuses what cannot be a trajectory, including positions beyond
``MAX_POSITION_M`` (millimetres). What remains can be a valid array in the wrong convention, which then
fails late as IK failures with no hint. ``convention_hints`` compares each candidate's first waypoint with
the robot's TCP at ``q_start`` (pre-manipulation plans start where the hand is, open):

- **frame**: the first waypoints are far (median > ``FRAME_HINT_M``) from the TCP: positions in the
  world or camera frame instead of the robot base frame;
- **quaternion order**: read as (qx, qy, qz, qw) the first orientations are far from the TCP's (median
  > ``QUAT_FAR_DEG``) but read as scalar-first (w, x, y, z) they are close (< ``QUAT_NEAR_DEG``);
- **gripper**: every candidate starts with the gripper command >= 0.5 (closed): a policy that emits the
  opening (1 = open) instead of the closedness.

The frame and quaternion hints are given only when no candidate was feasible (they explain a failure);
the gripper hint always (an inverted gripper is feasible, it just does the opposite). The hints are
returned as strings (``SelectionResult.warnings``); ``reranker.decision`` also issues each as a warning.
"""

from __future__ import annotations

import numpy as np

from reranker.trajectory import GRIPPER, POS, QUAT

FRAME_HINT_M = 0.2  # [m] median distance of the first waypoints from the TCP that earns the frame hint
QUAT_FAR_DEG = 60.0  # [deg] as given: median angle from the TCP's orientation above this ...
QUAT_NEAR_DEG = 30.0  # [deg] ... and, read scalar-first, below this: the quaternion-order hint
GRIPPER_CLOSED = 0.5


def quat_angle_deg(q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Rotation angle [deg] between unit quaternions ``q`` (..., 4) and ``q_ref`` (4,) (any component order,
    the same for both): ``2 acos |<q, q_ref>|``."""
    dot = np.abs(np.asarray(q) @ np.asarray(q_ref)) / np.linalg.norm(q, axis=-1)
    return np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))


def convention_hints(cands, q_start: np.ndarray, robot, *, any_feasible: bool) -> tuple[str, ...]:
    """Hints (strings) about candidates that look like another convention; see the module docstring."""
    first = np.stack([np.asarray(c[0], dtype=np.float64) for c in cands])  # (N, 8) waypoint 0 of each
    tcp = robot.fk_xyzquat(q_start)  # (7,) x, y, z [m], qx, qy, qz, qw
    hints = []
    if not any_feasible:
        d = np.linalg.norm(first[:, POS] - tcp[:3], axis=1)
        if np.median(d) > FRAME_HINT_M:
            off = np.median(first[:, POS] - tcp[:3], axis=0)
            hints.append(
                f"no candidate is feasible and their first waypoints lie {np.median(d):.2f} m (median) from the "
                f"hand at q_start ({', '.join(f'{v:.3f}' for v in tcp[:3])} m): if they should start there, check "
                f"that positions are in the robot base frame (the URDF root link of '{robot.name}'), not the world or "
                f"camera frame; a shift of about ({', '.join(f'{v:+.3f}' for v in off)}) m separates them")
        as_given = quat_angle_deg(first[:, QUAT], tcp[3:])
        scalar_first = quat_angle_deg(first[:, QUAT][:, [1, 2, 3, 0]], tcp[3:])
        if np.median(as_given) > QUAT_FAR_DEG and np.median(scalar_first) < QUAT_NEAR_DEG:
            hints.append(
                f"no candidate is feasible and their first orientations are {np.median(as_given):.0f} deg (median) "
                f"from the hand's at q_start, but {np.median(scalar_first):.0f} deg if read as scalar-first "
                "(w, x, y, z): columns 3:7 are (qx, qy, qz, qw), scalar last (reorder with x[..., [4, 5, 6, 3]])")
    if (first[:, GRIPPER] >= GRIPPER_CLOSED).all():
        hints.append(
            "every candidate starts with the gripper command >= 0.5 (closed); column 7 is the closedness, 0 = open, "
            "1 = closed: a policy that outputs the opening (1 = open) must pass 1 - g")
    return tuple(hints)
