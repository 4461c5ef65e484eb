"""The batched feasibility filter: N candidate trajectories in, N reports out.

All waypoints of all candidates go through the kinematics at once (``BatchKinematics``);
collisions use capsule lower bounds for every (pair, configuration) and coal only where a bound is
below the collision horizon; a segment between configurations is sampled only where the
swept-motion bound cannot certify it (see ``collision.py``); Ruckig runs only where the
closed-form duration bounds cannot decide (see ``timing.duration_bounds``).
"""

from __future__ import annotations

import contextlib

import numpy as np

from reranker.errors import InvalidInputError
from reranker.feasibility.collision import CollisionModel
from reranker.feasibility.common import joint_limit_distance, timing_reasons
from reranker.feasibility.config import FeasibilityConfig
from reranker.feasibility.report import FeasibilityReport, Margins, PathReport, Reason, make_report
from reranker.feasibility.scene import StaticScene
from reranker.ik import BatchSolution, IKStatus, solve_batch_arrays
from reranker.robots import Q_LIMIT_TOL_RAD, Robot, load_robot
from reranker.timing import JointLimits, duration_bounds
from reranker.trajectory import as_batch, valid_stack

_BLAS = None  # threadpoolctl's view of the loaded BLAS libraries, made on first use


def _single_threaded_blas():
    """A context limiting BLAS to one thread while the checker runs (via threadpoolctl if installed).

    The checker's products are tiny (3x4 @ 4xB frames, (pairs x nq) @ (nq x N T) motion bounds), yet
    the last ones pass OpenBLAS's threading threshold; its worker threads then spin and take the second
    core from the main thread (on 2 loaded cores the check ran 2x slower with them).
    """
    global _BLAS
    if _BLAS is None:
        with contextlib.suppress(ImportError):
            # numba loads SciPy's BLAS the first time it types a kernel (numba.np.arraymath), which would be
            # inside the first check, after the libraries to limit were listed: load it before listing them
            import scipy.linalg.cython_blas  # noqa: F401
        try:
            # threadpoolctl is optional: imported on use, its absence tolerated (below)
            from threadpoolctl import ThreadpoolController

            _BLAS = ThreadpoolController().select(user_api="blas")
        except Exception:  # threadpoolctl missing or failing: leave the threads as they are
            _BLAS = False
    return _BLAS.limit(limits=1) if _BLAS else contextlib.nullcontext()


class _FirstWaypoints:
    """The first waypoint (or sample) at which each ``Reason`` applies, per candidate: a report's
    ``reason_waypoints`` as the stages of a check find them, in any order."""

    def __init__(self, n: int) -> None:
        self.of: list[dict[Reason, int]] = [{} for _ in range(n)]

    def note(self, n: int, reason: Reason, t: int) -> None:
        """``reason`` applies to candidate ``n`` at waypoint ``t``."""
        found = self.of[n]
        found[reason] = min(t, found.get(reason, t))

    def note_first(self, reason: Reason, bad: np.ndarray) -> None:
        """``reason`` applies wherever ``bad (N, T)`` holds: at its first waypoint per candidate."""
        for n in np.flatnonzero(bad.any(axis=1)):
            self.note(int(n), reason, int(np.argmax(bad[n])))


def _segment_end_sums(d: np.ndarray, T: int) -> np.ndarray:
    """``d (rows, 1 + N T)`` at batch columns (0 = q_start, then waypoint (n, t) at 1 + n T + t) -> the sum of
    its values at the two ends of every segment ``(rows, N T)``: segment k = n T + s ends at column 1 + k and
    starts at column k, or 0 (q_start) when s = 0."""
    e = d[:, :-1] + d[:, 1:]  # (rows, N T)
    e[:, T::T] = d[:, :1] + d[:, T + 1::T]
    return e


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
            InvalidTrajectoryError: empty batch, wrong shape, NaN...; InvalidInputError: ``q_start`` not a finite
            (nq,) vector within the position limits (``Robot.validate_q_start``).
        """
        X: np.ndarray | list[np.ndarray] | None = valid_stack(candidates)
        if X is None:  # sequences of different lengths, EETrajectory objects, or invalid input (raises)
            X = as_batch(candidates)
        q0 = self.robot.validate_q_start(self.robot.q_start if q_start is None else q_start)
        if isinstance(X, np.ndarray):
            with _single_threaded_blas():
                return self._check_equal_length(X, q0)
        reports: dict[int, FeasibilityReport] = {}
        with _single_threaded_blas():
            for T in sorted({x.shape[0] for x in X}):  # one vectorised pass per trajectory length
                idx = [i for i, x in enumerate(X) if x.shape[0] == T]
                for i, rep in zip(idx, self._check_equal_length(np.stack([X[i] for i in idx]), q0), strict=True):
                    reports[i] = rep
        return [reports[i] for i in range(len(X))]

    def check_joint_path(self, q_path: np.ndarray) -> PathReport:
        """Check a joint path ``(K, nq)`` [rad] commanded as it stands: each configuration, and the straight
        segment between consecutive ones (a timed plan's samples, which the controller interpolates linearly),
        for self and scene collisions closer than ``collision_margin_m`` (with the same swept test as
        ``check``), and the URDF position limits (``Q_LIMIT_TOL_RAD``).

        Raises:
            InvalidInputError: ``q_path`` not a finite ``(K >= 1, nq)`` array.
        """
        Q = np.asarray(q_path, dtype=np.float64)
        if Q.ndim != 2 or len(Q) < 1 or Q.shape[1] != self.robot.nq or not np.isfinite(Q).all():
            raise InvalidInputError(f"q_path must be a finite (K >= 1, {self.robot.nq}) array [rad]; got shape "
                                    f"{Q.shape}")
        cfg, cm, robot = self.config, self.collision, self.robot
        found = _FirstWaypoints(1)  # one path; its samples are the waypoints
        out = ((Q < robot.q_lower - Q_LIMIT_TOL_RAD) | (Q > robot.q_upper + Q_LIMIT_TOL_RAD)).any(axis=1)
        if out.any():
            found.note(0, Reason.JOINT_LIMIT, int(np.argmax(out)))
        with _single_threaded_blas():
            F = cm.kin.transforms_compiled(Q.T, batch_last=True)  # (nj+1, 3, 4, K)
            body = cm.body_bounds(F)
            d_self, d_scene = self._distances(F, cfg.collision_horizon_m, body)  # (P, K), (S, K)
            for reason, d in ((Reason.SELF_COLLISION, d_self), (Reason.SCENE_COLLISION, d_scene)):
                hit = (d < cfg.collision_margin_m).any(axis=0)
                if hit.any():
                    found.note(0, reason, int(np.argmax(hit)))
            if len(Q) > 1:  # segment s: Q[s] -> Q[s + 1], reported at its end sample
                self._swept(Q[None], d_self, d_scene, found, body, cfg.collision_horizon_m, end_offset=1)
        d_min = min(float(d_self.min(initial=np.inf)), float(d_scene.min(initial=np.inf)), cfg.collision_horizon_m)
        samples = found.of[0]
        reasons = tuple(r for r in Reason if r in samples)
        return PathReport(not reasons, reasons, {r: samples[r] for r in reasons}, d_min)

    def _check_equal_length(self, X: np.ndarray, q0: np.ndarray) -> list[FeasibilityReport]:
        """The checks of ``check`` on ``X (N, T, 8)``, stage by stage: IK, the limits at each configuration,
        collisions at and between configurations, timing."""
        ik, paths = self._joint_paths(X, q0)
        found = _FirstWaypoints(len(X))
        F, w = self._frames(q0, ik.q)
        lim = self._note_configuration_limits(found, ik, w)
        d_min = self._note_collisions(found, F, paths)
        return self._reports(found, ik, paths, d_min, lim, w)

    def _joint_paths(self, X: np.ndarray, q0: np.ndarray) -> tuple[BatchSolution, np.ndarray]:
        """IK of every waypoint, and the joint paths ``(N, T + 1, nq)`` from ``q0`` through the solutions."""
        N, T = X.shape[:2]
        nq = self.robot.nq
        ik = solve_batch_arrays(self.robot, X, np.broadcast_to(q0, (N, nq)), self.config.ik)
        paths = np.empty((N, T + 1, nq))
        paths[:, 0], paths[:, 1:] = q0, ik.q
        return ik, paths

    def _frames(self, q0: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every configuration at once: the joint frames ``(nj+1, 3, 4, 1 + N T)`` of batch column 0 = ``q0``,
        then the waypoints ``Q (N, T, nq)``, (n, t) -> 1 + n T + t; the waypoints' manipulability ``(N, T)``
        (``manipulability_kernel``: the world-aligned ee Jacobian's ``sqrt(det(J J^T))``, compiled)."""
        kin = self.collision.kin
        N, T, nq = Q.shape
        Qall = np.empty((nq, 1 + N * T))
        Qall[:, 0], Qall[:, 1:] = q0, Q.reshape(N * T, nq).T
        F = kin.transforms_compiled(Qall, batch_last=True)  # (nj+1, 3, 4, 1 + N T) joint frames
        # the numba kernel is imported (and compiled) on first use: importing the checker loads no numba
        from reranker.feasibility.manipulability_kernel import manipulability

        w = np.empty(N * T)
        manipulability(F, 1, kin.ee_joint, np.ascontiguousarray(kin.ee_p, dtype=np.float64),
                       np.asarray(kin.prismatic, dtype=np.bool_), np.ascontiguousarray(kin.support[kin.ee_joint]), w)
        bad = np.flatnonzero(np.isnan(w))  # J J^T not positive definite: the numpy form, by LU
        if bad.size:
            Fb = F[..., 1 + bad]
            w[bad] = _manipulability(kin.ee_jacobian_world(Fb[:, :, :3], Fb[:, :, 3], kin.ee_transform(Fb)[:, 3]))
        return F, w.reshape(N, T)

    def _note_configuration_limits(self, found: _FirstWaypoints, ik: BatchSolution, w: np.ndarray) -> np.ndarray:
        """IK failures and branch flips, joint limits and singularities (manipulability ``w (N, T)``) at the
        waypoints; the distance to the joint limits [rad] ``(N, T)``."""
        cfg = self.config
        ik_failed = ik.status != IKStatus.CONVERGED
        found.note_first(Reason.IK_FAILED, ik_failed)
        found.note_first(Reason.IK_JUMP, ik.steps > cfg.ik.max_joint_jump_rad)
        lim = joint_limit_distance(self.robot, ik.q)  # (N, T)
        found.note_first(Reason.JOINT_LIMIT, lim < cfg.joint_limit_margin_rad)

        found.note_first(Reason.NEAR_SINGULAR, w < cfg.min_manipulability)
        return lim

    def _note_collisions(self, found: _FirstWaypoints, F: np.ndarray, paths: np.ndarray) -> np.ndarray:
        """Self and scene collisions at the configurations of ``F`` (q_start counts for every candidate) and
        between them; per batch column ``(1 + N T,)`` a distance saturated at the horizon whose minimum over a
        candidate's waypoints is its closest distance (``_waypoint_distances``)."""
        cfg = self.config
        N, T = paths.shape[0], paths.shape[1] - 1
        body = self.collision.body_bounds(F)
        d_self, d_scene = self._waypoint_distances(F, body, N, T)  # (P, B), (S, B)
        # np.asarray: numpy's stubs type a reduction along an axis as "a scalar or an array"
        coll_self = np.asarray((d_self < cfg.collision_margin_m).any(axis=0))  # (B,)
        coll_scene = np.asarray((d_scene < cfg.collision_margin_m).any(axis=0))
        d_min = np.minimum(np.minimum(d_self.min(axis=0, initial=np.inf), d_scene.min(axis=0, initial=np.inf)),
                           cfg.collision_horizon_m)
        for b in np.flatnonzero(coll_self | coll_scene):
            n, t = (0, 0) if b == 0 else divmod(b - 1, T)
            targets = range(N) if b == 0 else (n,)
            for m in targets:
                if coll_self[b]:
                    found.note(m, Reason.SELF_COLLISION, t)
                if coll_scene[b]:
                    found.note(m, Reason.SCENE_COLLISION, t)
        self._swept(paths, d_self, d_scene, found, body, cfg.collision_horizon_m)
        return d_min

    def _reports(self, found: _FirstWaypoints, ik: BatchSolution, paths: np.ndarray, d_min: np.ndarray,
                 lim: np.ndarray, w: np.ndarray) -> list[FeasibilityReport]:
        """Timing (the closed-form bounds, Ruckig where they cannot decide) and one report per candidate."""
        cfg, robot = self.config, self.robot
        N, T = lim.shape
        lo, hi = duration_bounds(paths, JointLimits.of(robot))  # (N,), (N,) [s]
        d_min_n = d_min[1:].reshape(N, T).min(axis=1)
        lim_n, w_n = lim.min(axis=1), w.min(axis=1)
        cap = cfg.max_duration_s
        reports = []
        for n in range(N):
            duration, bounds = None, (float("nan"), float("nan"))
            if Reason.IK_FAILED not in found.of[n]:
                if not cfg.exact_timing and (cap is None or hi[n] <= cap):  # timing_reasons' first case
                    bounds = (float(lo[n]), float(hi[n]))
                else:
                    timing, duration, bounds = timing_reasons(robot, paths[n], cfg, exact=cfg.exact_timing,
                                                              bounds=(lo[n], hi[n]))
                    for r, t in timing.items():
                        found.note(n, r, t)
            margins = Margins(float(d_min_n[n]), float(lim_n[n]), float(w_n[n]))
            reports.append(make_report(found.of[n], q_path=ik.q[n], margins=margins, duration_s=duration,
                                       duration_bounds_s=bounds, ik_pos_err=ik.pos_err[n], ik_rot_err=ik.rot_err[n]))
        return reports

    def _waypoint_distances(self, F: np.ndarray, body, N: int, T: int) -> tuple[np.ndarray, np.ndarray]:
        """``_distances`` of the batch columns of ``check`` (0 = q_start, then the N T waypoints), computing a
        scene pair's exact distance only where some reported field may depend on it.

        A report reads the scene distances at a candidate's waypoints through two numbers only: its closest
        distance (the minimum over its waypoints and pairs, saturated at the horizon) and its first waypoint
        closer than the margin. So first, per candidate, the entry with the smallest lower bound is computed
        exactly; that value (or the candidate's closest self distance, or the horizon) bounds its closest
        distance from above by ``U``. Then only the entries whose bound is below ``U`` (they may be the closest),
        or below the margin at a waypoint before the first contact found so far (they may move it), need coal:
        every other entry keeps its lower bound, which is at least the candidate's closest distance and, where it
        is below the margin, marks a contact at or after one already found (its first waypoint stays). The
        swept test reads these values as lower bounds only, which they are. Column 0 (q_start, every
        candidate's) is computed in full. The self pairs are all computed (they are rarely near).
        """
        cfg, cm = self.config, self.collision
        horizon, margin = cfg.collision_horizon_m, cfg.collision_margin_m
        lb_self, lb_scene = cm.lower_bounds_from(F, horizon, body)  # (P, B), (S, B)
        for p, b in zip(*np.nonzero(lb_self < horizon), strict=True):
            lb_self[p, b] = cm.exact_self_at(p, F, b)
        near_s, near_b = np.nonzero(lb_scene < horizon)
        if not near_s.size:
            return lb_self, lb_scene
        lb = lb_scene[near_s, near_b]
        n, t = np.divmod(near_b - 1, T)  # candidate and waypoint (n = -1: column 0)
        upper = np.full(N, horizon)  # U: an upper bound on each candidate's closest distance
        if len(lb_self):
            np.minimum(upper, lb_self[:, 1:].reshape(-1, N, T).min(axis=(0, 2)), out=upper)
        # round 1: column 0, and per candidate the entry of smallest lower bound
        order = np.lexsort((lb, n))
        lead = order[np.r_[True, n[order][1:] != n[order][:-1]]]  # first entry of each candidate in `order`
        first = np.zeros(len(lb), dtype=bool)
        first[lead] = True
        first |= n < 0
        idx = np.flatnonzero(first)
        exact = cm.exact_scene_batch(near_s[idx], near_b[idx], F)
        lb_scene[near_s[idx], near_b[idx]] = exact
        mine = n[idx] >= 0
        np.minimum.at(upper, n[idx][mine], exact[mine])
        t_hit = np.full(N, T)  # the first waypoint found closer than the margin, per candidate
        hit = mine & (exact < margin)
        np.minimum.at(t_hit, n[idx][hit], t[idx][hit])
        # round 2: the entries that may be a candidate's closest, or move its first contact
        rest = ~first & (n >= 0)
        nr = np.where(rest, n, 0)
        need = rest & ((lb < upper[nr]) | ((lb < margin) & (t < t_hit[nr])))
        idx = np.flatnonzero(need)
        if idx.size:
            lb_scene[near_s[idx], near_b[idx]] = cm.exact_scene_batch(near_s[idx], near_b[idx], F)
        return lb_self, lb_scene

    def _distances(self, F: np.ndarray, horizon: float, body=None) -> tuple[np.ndarray, np.ndarray]:
        """Lower bounds on every distance [m], replaced by coal's exact value where the bound < ``horizon``."""
        cm = self.collision
        lb_self, lb_scene = cm.lower_bounds_from(F, horizon, body)  # (P, B), (S, B)
        for p, b in zip(*np.nonzero(lb_self < horizon), strict=True):
            lb_self[p, b] = cm.exact_self_at(p, F, b)
        near_s, near_b = np.nonzero(lb_scene < horizon)
        if near_s.size:
            lb_scene[near_s, near_b] = cm.exact_scene_batch(near_s, near_b, F)
        return lb_self, lb_scene

    def _swept(self, paths: np.ndarray, d_self: np.ndarray, d_scene: np.ndarray, found: _FirstWaypoints,
               body=None, horizon: float | None = None, end_offset: int = 0) -> None:
        """Collisions between configurations: sample the segments the motion bound cannot certify; a contact in
        segment s (``paths[n, s] -> paths[n, s + 1]``) is noted at waypoint ``s + end_offset``.

        A pair's distance along a segment whose points move at most ``mu`` (its motion bound) is at least
        ``(d_a + d_b - mu) / 2``; the segment is certified for the pair when that exceeds the margin,
        ``d_a + d_b - mu > 2 margin``, as in the bisection of ``_sample_segments``. (Certifying at
        ``d_a + d_b > mu``, contact-free only, passed self-contacts 2.8 mm deep into the 5 mm margin between
        clear waypoints: benchmarks/results/reference.md.) With the coarse ``body`` bounds
        (``CollisionModel.body_bounds``) of the same columns, a segment whose two end configurations are clear
        of ``horizon`` for every body pair (so every pair's distance there is its body pair's bound) is first
        tested per body pair against the largest motion bound of its pairs; only the segments that test cannot
        certify get the per-pair test.
        """
        cm = self.collision
        two_margins = 2.0 * self.config.collision_margin_m
        N, T1, nq = paths.shape
        T = T1 - 1
        adq = np.abs(np.diff(paths, axis=1).reshape(N * T, nq)).T  # (nq, N T) segment (n, s): path[n, s] -> [n, s+1]

        segs = np.arange(N * T)
        if body is not None:
            clean = np.ones(N * T + 1, dtype=bool)
            ok = np.ones(N * T, dtype=bool)
            for d, rho in zip(body, (cm.rho_body_self, cm.rho_body_scene), strict=True):
                if len(d):
                    clean &= (d >= horizon).all(axis=0)
                    ok &= (_segment_end_sums(d, T) - rho @ adq > two_margins).all(axis=0)
            ok &= _segment_end_sums(clean[None].astype(float), T)[0] == 2.0  # both ends clean
            segs = np.flatnonzero(~ok)
        unsafe = np.zeros(N * T, dtype=bool)
        if segs.size:
            col_end = segs + 1
            col_start = np.where(segs % T == 0, 0, segs)
            sub = adq[:, segs]
            for d, rho in ((d_self, cm.rho_self), (d_scene, cm.rho_scene)):
                if len(d):
                    unsafe[segs] |= (d[:, col_start] + d[:, col_end] - rho @ sub <= two_margins).any(axis=0)
        todo = np.flatnonzero(unsafe)
        if todo.size:
            self._sample_segments(paths, todo, d_self, d_scene, found, end_offset)

    def _sample_segments(self, paths: np.ndarray, todo: np.ndarray, d_self: np.ndarray, d_scene: np.ndarray,
                         found: _FirstWaypoints, end_offset: int = 0) -> None:
        """Collisions inside the segments ``todo`` (k = n T + s), decided on interior configurations
        spaced so that no robot point moves more than ``swept_resolution_m`` between two of them, by
        bisection, pair by pair: a stretch of a segment between two configurations where a pair's distances
        are known is done for that pair when the motion bound certifies every distance of the pair inside it
        above the margin (``d_a + d_b - L > 2 margin``, L the pair's motion bound over the stretch: a distance
        changes at most as fast as the points move), and split at its middle interior configuration otherwise.
        A pair certified over a stretch stays certified over its halves, so only the pairs not yet certified
        are computed at a middle configuration (the whole-batch bisection computed every pair there, and
        re-tested the certified ones against the new, looser end bounds). A stretch of a pair is also done
        when its kind (self, scene) is already settled for its candidate (a contact at or before this
        segment: no later one moves that reason's first waypoint). Certifying on one kind alone must never
        be done (certifying a stretch on either kind let self-contacts 2.8 mm deep into the margin pass
        between grid configurations, benchmarks/results/reference.md): every pair is followed until it is
        certified or settled. Every interior configuration where a pair is closer than the margin lies in
        stretches of that pair that are never certified, so it is reached: the same verdicts and reasons as
        checking all of them (tested against the reference), with far fewer distance queries.
        """
        cm, cfg = self.collision, self.config
        N, T1, nq = paths.shape
        T = T1 - 1
        margin = cfg.collision_margin_m
        n, s = np.divmod(todo, T)
        a, step = paths[n, s], paths[n, s + 1] - paths[n, s]  # (K, nq)
        pieces = np.ceil(cm.motion_bounds(step).max(axis=0) / cfg.swept_resolution_m).astype(np.int64)  # (K,)
        adq = np.abs(step).T  # (nq, K)
        col_end, col_start = todo + 1, np.where(s == 0, 0, todo)
        span = int(pieces.max()) + 1  # configuration key: segment index * span + interior index
        # per kind (self, scene), the first waypoint each candidate is already known to fail at: a stretch of a
        # later segment cannot move that reason's first waypoint, so it needs no more work for that kind
        first = []
        for d in (d_self, d_scene):
            hit = np.asarray((d < margin).any(axis=0)) if len(d) else np.zeros(d.shape[1], dtype=bool)  # (1 + N T,)
            at = hit[1:].reshape(N, T)
            f = np.where(at.any(axis=1), np.argmax(at, axis=1), T)
            first.append(np.zeros(N, dtype=np.int64) if hit[0] else f)
        # per kind, the stretches of its pairs: pair p, segment k, from interior index i0 to i1 out of pieces[k],
        # the pair's motion bound over the whole segment and its distances at both ends
        stretches = []
        for d, rho in ((d_self, cm.rho_self), (d_scene, cm.rho_scene)):
            L = rho @ adq  # (pairs, K)
            p, k = np.nonzero(d[:, col_start] + d[:, col_end] - L <= 2 * margin)
            stretches.append((p, k, np.zeros(len(k), dtype=np.int64), pieces[k], L[p, k], d[p, col_start[k]],
                              d[p, col_end[k]]))
        reasons = (Reason.SELF_COLLISION, Reason.SCENE_COLLISION)
        while True:
            for kind, (p, k, i0, i1, L, d0, d1) in enumerate(stretches):
                frac = (i1 - i0) / np.maximum(pieces[k], 1)
                done = d0 + d1 - L * frac > 2 * margin
                done |= first[kind][n[k]] <= s[k]
                done |= (i1 - i0) <= 1  # no interior configuration left inside
                keep = ~done
                stretches[kind] = tuple(x[keep] for x in (p, k, i0, i1, L, d0, d1))
            if not any(len(st[0]) for st in stretches):
                return
            # the middle configurations of every stretch left, each computed once
            mids = [(st[2] + st[3]) // 2 for st in stretches]
            keys, at = np.unique(np.concatenate([st[1] * span + m for st, m in zip(stretches, mids, strict=True)]),
                                 return_inverse=True)
            kq, iq = np.divmod(keys, span)
            Q = a[kq] + (iq / pieces[kq])[:, None] * step[kq]
            F = cm.kin.transforms_compiled(Q)
            cols = np.split(at.ravel(), [len(stretches[0][0])])
            for kind, ((p, k, i0, i1, L, d0, d1), mid, col) in enumerate(zip(stretches, mids, cols, strict=True)):
                dm = self._distances_at(F, kind == 1, p, col, margin)
                for j in np.flatnonzero(dm < margin):
                    nn, ss = int(n[k[j]]), int(s[k[j]])
                    found.note(nn, reasons[kind], ss + end_offset)
                    first[kind][nn] = min(first[kind][nn], ss)
                # both halves go on: [i0, mid] and [mid, i1]
                stretches[kind] = (np.concatenate([p, p]), np.concatenate([k, k]), np.concatenate([i0, mid]),
                                   np.concatenate([mid, i1]), np.concatenate([L, L]), np.concatenate([d0, dm]),
                                   np.concatenate([dm, d1]))

    def _distances_at(self, F: np.ndarray, scene: bool, pairs: np.ndarray, cols: np.ndarray,
                      horizon: float) -> np.ndarray:
        """``_distances`` entry by entry: pair ``pairs[e]`` (scene pairs if ``scene``, else self pairs) at column
        ``cols[e]`` of ``F``, the lower bound replaced by coal's exact value where it is below ``horizon``."""
        cm = self.collision
        d = cm.lower_bounds_at(F, scene, pairs, cols, horizon)
        near = np.flatnonzero(d < horizon)
        if near.size:
            if scene:  # only compared with the margin and used as lower bounds: the compiled face test
                d[near] = cm.scene_distances_at(pairs[near], cols[near], F)
            else:
                for e in near:
                    d[e] = cm.exact_self_at(int(pairs[e]), F, int(cols[e]))
        return d


def _cholesky(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batch-last Cholesky ``A = L L^T`` of ``A (n, n, B)``: ``L (n, n, B)``, pivots ``d = L_jj^2 (n, B)``
    and ``1 / L_jj (n, B)``. A pivot <= 0 (not positive definite) leaves NaN / inf in its column."""
    n, B = A.shape[0], A.shape[-1]
    L = np.zeros((n, n, B))
    d = np.empty((n, B))
    inv = np.empty((n, B))
    with np.errstate(invalid="ignore", divide="ignore"):
        for j in range(n):
            if j:
                np.subtract(A[j, j], np.einsum("kb,kb->b", L[j, :j], L[j, :j]), out=d[j])
            else:
                d[0] = A[0, 0]
            np.sqrt(d[j], out=inv[j])
            np.divide(1.0, inv[j], out=inv[j])
            if j + 1 < n:
                col = A[j + 1:, j] - np.einsum("ikb,kb->ib", L[j + 1:, :j], L[j, :j]) if j else A[1:, 0]
                np.multiply(col, inv[j], out=L[j + 1:, j])
    return L, d, inv


def _cholesky_pivots(A: np.ndarray) -> np.ndarray:
    """Squared Cholesky pivots ``(n, B)`` of ``A (n, n, B)``: ``det A = prod``; all > 0 iff A is PD."""
    return _cholesky(A)[1]


def _manipulability(J: np.ndarray) -> np.ndarray:
    """Yoshikawa ``sqrt(det(J J^T))`` of world-aligned ee Jacobians ``J (6, nq, B)``, ``(B,)``: the numpy form of
    ``manipulability_kernel`` (which the checker runs), kept as its reference in the tests.

    ``det`` from a batch-last Cholesky of ``J J^T`` (product of the squared pivots); rows where it breaks
    down (rank-deficient) go to ``np.linalg.det`` as before.
    """
    A = np.einsum("kib,lib->klb", J, J)  # (6, 6, B)
    d = _cholesky_pivots(A)  # (6, B) squared pivots
    det = d.prod(axis=0)
    bad = ~(d > 0).all(axis=0)
    if bad.any():
        det[bad] = np.linalg.det(A[..., bad].transpose(2, 0, 1))
    return np.sqrt(np.maximum(det, 0.0))
