"""The batched feasibility filter: N candidate trajectories in, N reports out.

All waypoints of all candidates go through the kinematics at once (``BatchKinematics``);
collisions use capsule lower bounds for every (pair, configuration) and coal only where a bound is
below the collision horizon; a segment between configurations is sampled only where the
swept-motion bound cannot certify it (see ``collision.py``); Ruckig runs only where the
closed-form duration bounds cannot decide (see ``timing.duration_bounds``).
"""

from __future__ import annotations

import numpy as np

from reranker.feasibility.collision import CollisionModel
from reranker.feasibility.common import interior_points, joint_limit_distance, timing_reasons
from reranker.feasibility.config import FeasibilityConfig
from reranker.feasibility.report import FeasibilityReport, Margins, Reason, make_report
from reranker.feasibility.scene import StaticScene
from reranker.ik import IKStatus, solve_batch_ik
from reranker.robots import Robot, load_robot
from reranker.timing import JointLimits, duration_bounds
from reranker.trajectory import as_batch


class FeasibilityChecker:
    """``FeasibilityChecker(robot, scene, config).check(candidates, q_start) -> list[FeasibilityReport]``."""

    def __init__(self, robot: Robot | str = "panda", scene: StaticScene | None = None,
                 config: FeasibilityConfig | None = None) -> None:
        self.robot = load_robot(robot)
        self.scene = StaticScene.table() if scene is None else scene
        self.config = FeasibilityConfig() if config is None else config
        self.collision = CollisionModel(self.robot, self.scene)

    def check(self, candidates, q_start=None) -> list[FeasibilityReport]:
        """Check a batch: a sequence of ``(T, 8)`` trajectories (or ``(N, T, 8)``) from ``q_start (nq,)``.

        Raises:
            InvalidTrajectoryError: empty batch, wrong shape, NaN...; InvalidInputError: bad ``q_start``.
        """
        X = as_batch(candidates)
        q0 = self.robot.validate_q(self.robot.q_start if q_start is None else q_start, name="q_start")
        reports: list[FeasibilityReport | None] = [None] * len(X)
        for T in sorted({x.shape[0] for x in X}):  # one vectorised pass per trajectory length
            idx = [i for i, x in enumerate(X) if x.shape[0] == T]
            for i, rep in zip(idx, self._check_equal_length(np.stack([X[i] for i in idx]), q0), strict=True):
                reports[i] = rep
        return reports

    def _check_equal_length(self, X: np.ndarray, q0: np.ndarray) -> list[FeasibilityReport]:
        cfg, robot, cm = self.config, self.robot, self.collision
        N, T = X.shape[:2]
        iks = solve_batch_ik(robot, X, q0, cfg.ik)
        Q = np.stack([r.q for r in iks])  # (N, T, nq)
        paths = np.concatenate([np.broadcast_to(q0, (N, 1, robot.nq)), Q], axis=1)  # (N, T+1, nq)
        found = [dict() for _ in range(N)]

        def note(n: int, reason: Reason, t: int) -> None:
            found[n][reason] = min(t, found[n].get(reason, t))

        for n, r in enumerate(iks):
            bad = np.flatnonzero(r.status != IKStatus.CONVERGED)
            if bad.size:
                note(n, Reason.IK_FAILED, int(bad[0]))
            if not r.jump_ok:
                steps = np.abs(np.diff(paths[n], axis=0)).max(axis=1)
                note(n, Reason.IK_JUMP, int(np.argmax(steps > cfg.ik.max_joint_jump_rad)))
        lim = joint_limit_distance(robot, Q)  # (N, T)
        for n in np.flatnonzero((lim < cfg.joint_limit_margin_rad).any(axis=1)):
            note(n, Reason.JOINT_LIMIT, int(np.argmax(lim[n] < cfg.joint_limit_margin_rad)))

        # --- every configuration at once: column 0 = q_start, then the waypoints (n, t) -> 1 + n T + t
        Qall = np.vstack([q0[None], Q.reshape(N * T, -1)])  # (1 + N T, nq)
        oR, op = cm.kin.joint_placements(Qall)
        _, p_ee = cm.kin.ee_placement(oR, op)
        J = cm.kin.ee_jacobian_world(oR, op, p_ee).transpose(2, 0, 1)[1:]  # (N T, 6, nq)
        w = np.sqrt(np.maximum(np.linalg.det(J @ np.swapaxes(J, 1, 2)), 0.0)).reshape(N, T)
        for n in np.flatnonzero((w < cfg.min_manipulability).any(axis=1)):
            note(n, Reason.NEAR_SINGULAR, int(np.argmax(w[n] < cfg.min_manipulability)))

        d_self, d_scene = self._distances(oR, op, cfg.collision_horizon_m)  # (P, B), (S, B)
        coll_self = (d_self < cfg.collision_margin_m).any(axis=0)  # (B,)
        coll_scene = (d_scene < cfg.collision_margin_m).any(axis=0)
        d_min = np.minimum(np.vstack([d_self, d_scene]).min(axis=0, initial=np.inf), cfg.collision_horizon_m)
        for b in np.flatnonzero(coll_self | coll_scene):
            n, t = (0, 0) if b == 0 else divmod(b - 1, T)
            targets = range(N) if b == 0 else (n,)
            for m in targets:
                if coll_self[b]:
                    note(m, Reason.SELF_COLLISION, t)
                if coll_scene[b]:
                    note(m, Reason.SCENE_COLLISION, t)
        self._swept(paths, d_self, d_scene, note)

        lo, hi = duration_bounds(paths, JointLimits.of(robot))  # (N,), (N,) [s]
        reports = []
        for n in range(N):
            duration, bounds = None, (float("nan"), float("nan"))
            if Reason.IK_FAILED not in found[n]:
                timing, duration, bounds = timing_reasons(robot, paths[n], cfg, exact=cfg.exact_timing,
                                                          bounds=(lo[n], hi[n]))
                for r, t in timing.items():
                    note(n, r, t)
            margins = Margins(float(d_min[1 + n * T: 1 + (n + 1) * T].min()), float(lim[n].min()), float(w[n].min()))
            reports.append(make_report(found[n], q_path=Q[n], margins=margins, duration_s=duration,
                                       duration_bounds_s=bounds, ik_pos_err=iks[n].pos_err, ik_rot_err=iks[n].rot_err))
        return reports

    def _distances(self, oR: list, op: list, horizon: float) -> tuple[np.ndarray, np.ndarray]:
        """Lower bounds on every distance [m], replaced by coal's exact value where the bound < ``horizon``."""
        cm = self.collision
        lb_self, lb_scene = cm.lower_bounds(oR, op, horizon)  # (P, B), (S, B)
        near_self, near_scene = np.nonzero(lb_self < horizon), np.nonzero(lb_scene < horizon)
        if near_self[0].size or near_scene[0].size:
            place = cm.geometry_placements(oR, op)
            for p, b in zip(*near_self, strict=True):
                lb_self[p, b] = cm.exact_self(p, place, b)
            for s, b in zip(*near_scene, strict=True):
                lb_scene[s, b] = cm.exact_scene(s, place, b)
        return lb_self, lb_scene

    def _swept(self, paths: np.ndarray, d_self: np.ndarray, d_scene: np.ndarray, note) -> None:
        """Collisions between configurations: sample the segments the motion bound cannot certify."""
        cm, cfg = self.collision, self.config
        N, T1, nq = paths.shape
        T = T1 - 1
        dq = np.diff(paths, axis=1).reshape(N * T, nq)  # segment (n, s): path[n, s] -> path[n, s+1]
        mu = cm.motion_bounds(dq)  # (G, N T)
        col_end = 1 + np.arange(N * T)  # batch column of each segment's end configuration
        col_start = np.where(np.arange(N * T) % T == 0, 0, col_end - 1)
        g1, g2 = cm.self_pairs[:, 0], cm.self_pairs[:, 1]
        unsafe_self = (d_self[:, col_start] + d_self[:, col_end] <= mu[g1] + mu[g2]).any(axis=0)  # (N T,)
        unsafe_scene = (d_scene[:, col_start] + d_scene[:, col_end] <= mu[cm.scene_pairs[:, 0]]).any(axis=0)
        todo = np.flatnonzero(unsafe_self | unsafe_scene)
        if not todo.size:
            return
        owners, configs = [], []
        for k in todo:
            n, s = divmod(int(k), T)
            pts = interior_points(cm, paths[n], s, cfg)
            owners += [(n, s)] * len(pts)
            configs.append(pts)
        Qin = np.vstack(configs)
        if not len(Qin):
            return
        oR, op = cm.kin.joint_placements(Qin)
        d_self_in, d_scene_in = self._distances(oR, op, cfg.collision_margin_m)
        hit_self = (d_self_in < cfg.collision_margin_m).any(axis=0)
        hit_scene = (d_scene_in < cfg.collision_margin_m).any(axis=0)
        for b in np.flatnonzero(hit_self | hit_scene):
            n, s = owners[b]
            if hit_self[b]:
                note(n, Reason.SELF_COLLISION, s)
            if hit_scene[b]:
                note(n, Reason.SCENE_COLLISION, s)
