"""The one-candidate reference check: plain loops over waypoints with Pinocchio and coal calls.

It follows the same rules as ``FeasibilityChecker`` without any of its shortcuts (every pair
exact at every waypoint and at every interior point of every segment, pin's own IK loop, FK and
Jacobians); ``tests/test_feasibility.py`` checks that the two agree.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from reranker.feasibility.collision import CollisionModel
from reranker.feasibility.common import interior_points, joint_limit_distance, timing_reasons
from reranker.feasibility.config import FeasibilityConfig
from reranker.feasibility.report import FeasibilityReport, Margins, Reason, make_report
from reranker.ik import IKStatus, solve_path_ik_reference
from reranker.robots import Robot


def _distances(robot: Robot, gm, gd, q: np.ndarray) -> np.ndarray:
    pin.updateGeometryPlacements(robot.model, robot.data, gm, gd, q)
    pin.computeDistances(gm, gd)
    return np.array([r.min_distance for r in gd.distanceResults])


def check_one_reference(robot: Robot, cm: CollisionModel, trajectory: np.ndarray, q_start: np.ndarray,
                        config: FeasibilityConfig | None = None) -> FeasibilityReport:
    """Check one ``(T, 8)`` trajectory from ``q_start (nq,)``."""
    config = FeasibilityConfig() if config is None else config
    ik = solve_path_ik_reference(robot, trajectory, q_start, config.ik)
    gm, n_self = cm.pin_geometry()
    gd = pin.GeometryData(gm)
    path = np.vstack([q_start, ik.q])  # (T+1, nq): path[t+1] reaches waypoint t
    T = ik.q.shape[0]
    found: dict[Reason, int] = {}

    def note(reason: Reason, t: int) -> None:
        found.setdefault(reason, t)

    bad_ik = np.flatnonzero(ik.status != IKStatus.CONVERGED)
    if bad_ik.size:
        note(Reason.IK_FAILED, int(bad_ik[0]))
    steps = np.abs(np.diff(path, axis=0)).max(axis=1)  # (T,)
    jumps = np.flatnonzero(steps > config.ik.max_joint_jump_rad)
    if jumps.size:
        note(Reason.IK_JUMP, int(jumps[0]))
    lim = joint_limit_distance(robot, ik.q)  # (T,)
    if (lim < config.joint_limit_margin_rad).any():
        note(Reason.JOINT_LIMIT, int(np.argmax(lim < config.joint_limit_margin_rad)))
    w = np.empty(T)
    for t in range(T):
        J = pin.computeFrameJacobian(robot.model, robot.data, ik.q[t], robot.ee_frame_id, pin.LOCAL_WORLD_ALIGNED)
        w[t] = np.sqrt(max(np.linalg.det(J @ J.T), 0.0))
    if (w < config.min_manipulability).any():
        note(Reason.NEAR_SINGULAR, int(np.argmax(w < config.min_manipulability)))

    def collide(d: np.ndarray, t: int) -> None:
        if (d[:n_self] < config.collision_margin_m).any():
            note(Reason.SELF_COLLISION, t)
        if (d[n_self:] < config.collision_margin_m).any():
            note(Reason.SCENE_COLLISION, t)

    d_min = config.collision_horizon_m
    for s in range(T):  # segment path[s] -> path[s+1] ends at waypoint s
        for q in interior_points(cm, path, s, config):
            collide(_distances(robot, gm, gd, q), s)
        d = _distances(robot, gm, gd, path[s + 1])
        collide(d, s)
        d_min = min(d_min, float(d.min()) if d.size else d_min)
    d0 = _distances(robot, gm, gd, path[0])
    collide(d0, 0)

    duration, bounds = None, (float("nan"), float("nan"))
    if Reason.IK_FAILED not in found:
        timing, duration, bounds = timing_reasons(robot, path, config, exact=True)
        for r, t in timing.items():
            note(r, t)
    margins = Margins(d_min, float(lim.min()), float(w.min()))
    return make_report(found, q_path=ik.q, margins=margins, duration_s=duration, duration_bounds_s=bounds,
                       ik_pos_err=ik.pos_err, ik_rot_err=ik.rot_err)
