"""Warm-started damped-least-squares IK along end-effector paths, vectorised over candidates.

For each waypoint with desired placement ``oMdes`` the solver iterates (Pinocchio's
``examples/inverse-kinematics.py``, on the manifold, body-frame error):

    err = log6(oMf(q)^-1 oMdes)                      (6,)   [m, rad]
    dq  = J^T (J J^T + lambda I)^-1 err               J = frame Jacobian in LOCAL, (6, nq)
    q  <- clip(integrate(q, alpha dq), q_lower, q_upper)   alpha caps |dq|_inf at max_step_rad

For 1-DoF joints ``pin.integrate(q, v) = q + v``, which is what the batch applies. The batch
works batch-last (``(.., B)`` arrays) and in world axes: the step is the same with the error rotated
into the world and the world-aligned Jacobian (``_world_errors``); ``J J^T + lambda I`` is solved by
LAPACK for small batches and by a batch-last 6x6 Cholesky for large ones. Rows stop as soon as they
converge (zero steps while most rows still iterate, a compacted batch once few do).

Warm start along the path: keyframes every ``keyframe_stride`` waypoints are solved in order
(each from the previous keyframe's solution), then the waypoints between
keyframes start from the joint-space interpolation of their two keyframes and are solved all at
once. The joint path therefore stays on one IK branch; a step larger than ``max_joint_jump_rad``
between consecutive configurations (start configuration included) is reported (a branch flip).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import pinocchio as pin

from reranker.errors import InvalidInputError
from reranker.kinematics import NEAR_PI, SMALL_ANGLE, BatchKinematics, log3, log6, rotation_angle
from reranker.robots import Robot
from reranker.trajectory import POS, QUAT, validate_trajectory


class IKStatus(IntEnum):
    CONVERGED = 0  # position and orientation errors within the tolerances
    NOT_CONVERGED = 1  # iteration budget spent with an error above a tolerance


@dataclass(frozen=True)
class IKConfig:
    """Tolerances and solver settings of ``solve_path_ik``."""

    # --- acceptance
    pos_tol_m: float = 1e-3  # ||p_des - p|| [m]
    rot_tol_rad: float = 1e-2  # angle of R^T R_des [rad]
    max_joint_jump_rad: float = 0.5  # largest |q[t+1] - q[t]|_inf before it counts as a branch flip [rad]
    # --- solver
    damping: float = 1e-4  # lambda of the damped pseudo-inverse [m^2]
    max_step_rad: float = 0.5  # cap on |dq|_inf per iteration [rad]
    max_iters_first: int = 100  # iterations for the first waypoint (far from q_start)
    max_iters: int = 20  # iterations for every other waypoint
    refine_fraction: float = 0.5  # iterate until errors are below this fraction of the tolerances
    keyframe_stride: int = 8  # solve every stride-th waypoint sequentially, the rest in one batch
    # Stop solving a path at the first keyframe where it fails (not converged, or with stride 1 a joint
    # jump over max_joint_jump_rad): the path is refused anyway, and the configurations after an
    # unreachable waypoint mean nothing. Its later waypoints then report NOT_CONVERGED with infinite
    # errors and hold the last solution; the other paths of the batch are solved as without it. A waypoint
    # that cannot reach the tolerance in its iterations left at its current rate stops (``_STALL_ERROR``).
    early_exit: bool = False

    def __post_init__(self) -> None:
        for key in ("pos_tol_m", "rot_tol_rad", "max_joint_jump_rad", "damping", "max_step_rad", "refine_fraction"):
            if not getattr(self, key) > 0:
                raise InvalidInputError(f"IKConfig.{key} must be positive; got {getattr(self, key)}")
        for key in ("max_iters_first", "max_iters", "keyframe_stride"):
            if getattr(self, key) < 1:
                raise InvalidInputError(f"IKConfig.{key} must be >= 1; got {getattr(self, key)}")


@dataclass(frozen=True)
class PathIKResult:
    """IK of one path of T waypoints.

    Attributes:
        q: ``(T, nq)`` joint configurations [rad]; ``q[t]`` reaches waypoint t.
        pos_err: ``(T,)`` position error [m]; rot_err: ``(T,)`` orientation error [rad].
        status: ``(T,)`` ``IKStatus`` values (int8).
        max_joint_jump: largest ``|q[t] - q[t-1]|_inf`` along ``[q_start, q[0], ..., q[T-1]]`` [rad].
        jump_index: waypoint t where that step ends (0 = the step from q_start to q[0]).
        jump_ok: ``max_joint_jump <= IKConfig.max_joint_jump_rad``.
    """

    q: np.ndarray
    pos_err: np.ndarray
    rot_err: np.ndarray
    status: np.ndarray
    max_joint_jump: float
    jump_index: int
    jump_ok: bool

    @property
    def converged(self) -> bool:
        """Every waypoint reached within tolerance."""
        return bool(np.all(self.status == IKStatus.CONVERGED))

    @property
    def first_failure(self) -> int | None:
        """First waypoint that did not converge, or None."""
        bad = np.flatnonzero(self.status != IKStatus.CONVERGED)
        return int(bad[0]) if bad.size else None


def batch_kinematics(robot: Robot) -> BatchKinematics:
    kin = getattr(robot, "_batch_kinematics", None)
    if kin is None:
        kin = BatchKinematics(robot.model, robot.ee_frame_id)
        robot._batch_kinematics = kin
    return kin


def targets_from_trajectories(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(..., 8)`` rows -> ``R_base_des (..., 3, 3)`` and ``p_base_des (..., 3)`` [m]."""
    qx, qy, qz, qw = (X[..., QUAT][..., k] for k in range(4))
    R = np.stack([
        np.stack([1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)], -1),
        np.stack([2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)], -1),
        np.stack([2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)], -1),
    ], -2)
    return R, X[..., POS].copy()


def _pose_errors(kin, q, R_des, p_des):
    """Errors at ``q (B, nq)``: pos [m] (B,), rot [rad] (B,), body error (B, 6), LOCAL Jacobian (B, 6, nq).

    The straightforward batch-first form (kept for reference and tests); the solver uses ``_world_errors``.
    """
    R, p, J = kin.ee_pose_and_jacobian(q)  # (B,3,3) (B,3) (B,6,nq) world-aligned
    Rt = np.swapaxes(R, 1, 2)
    dp = p_des - p  # (B, 3)
    R_err = Rt @ R_des  # (B, 3, 3) = R^T R_des
    err = log6(R_err, np.einsum("bij,bj->bi", Rt, dp))  # (B, 6) log6(oMf^-1 oMdes)
    J_local = np.concatenate([Rt @ J[:, :3], Rt @ J[:, 3:]], axis=1)  # (B, 6, nq)
    return np.linalg.norm(dp, axis=1), rotation_angle(R_err), err, J_local


_ROT1, _ROT2 = [1, 2, 0], [2, 0, 1]  # (a x b) = a[_ROT1] b[_ROT2] - a[_ROT2] b[_ROT1] on axis 0


def _world_errors(E, R_des, p_des):
    """Pose error of the ee at ``E = [R | p] (3,4,B)`` towards ``R_des (3,3,B), p_des (3,B)``, batch-last.

    Returns pos [m] (B,), rot [rad] (B,) and ``e_w (6, B)``: the body error ``log6(oMf^-1 oMdes)``
    rotated into the world axes, ``e_w = diag(R, R) e``. With ``w_w = R w = log3(R_des R^T)`` and
    ``V(R w) = R V(w) R^T``, ``e_w = (V(w_w)^-1 dp, w_w)``, ``dp = p_des - p``. The DLS step is the same
    in either axes: for ``J_l = diag(R^T, R^T) J_w``,
    ``J_l^T (J_l J_l^T + lambda I)^-1 e = J_w^T (J_w J_w^T + lambda I)^-1 e_w``.
    """
    R, p = E[:, :3], E[:, 3]
    B = p.shape[1]
    dp = p_des - p  # (3, B)
    pos = np.sqrt(np.einsum("ib,ib->b", dp, dp))
    M = np.einsum("ikb,jkb->ijb", R_des, R)  # (3, 3, B) R_des R^T
    cos = M[0, 0] + M[1, 1]
    cos += M[2, 2]
    cos -= 1.0
    cos *= 0.5
    np.clip(cos, -1.0, 1.0, out=cos)
    theta = np.arccos(cos)  # (B,) angle of R^T R_des
    e = np.empty((6, B))
    w = e[3:]
    np.subtract(M[_ROT2, _ROT1], M[_ROT1, _ROT2], out=w)  # vee(M - M^T)
    s = np.sin(theta)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = theta / (2.0 * s)  # log3: w = theta / (2 sin theta) vee(M - M^T)
        t2 = theta * theta
        # V^-1 = I - [w]/2 + c [w]^2, c = (1 - theta sin / (2 (1 - cos))) / theta^2 (-> 1/12 + theta^2/720 + ...)
        c = (1.0 - theta * s / (2.0 * (1.0 - cos))) / t2
    small = theta < SMALL_ANGLE
    if small.any():
        scale[small] = 0.5 + t2[small] / 12.0
    w *= scale
    near_pi = theta > np.pi - NEAR_PI
    if near_pi.any():  # the axis from the symmetric part of R_des R^T (``log3``), rare
        w[:, near_pi] = log3(M[..., near_pi].transpose(2, 0, 1)).T
    taylor = theta < 1e-2
    if taylor.any():
        t2s = t2[taylor]
        c[taylor] = 1.0 / 12.0 + t2s * (1.0 / 720.0 + t2s / 30240.0)
    # v = dp - w x dp / 2 + c w x (w x dp),  w x (w x dp) = w (w . dp) - theta^2 dp
    wxp = w[_ROT1] * dp[_ROT2]
    wxp -= w[_ROT2] * dp[_ROT1]
    wxp *= -0.5
    v = e[:3]
    np.multiply(dp, 1.0 - c * np.einsum("ib,ib->b", w, w), out=v)
    v += wxp
    v += (c * np.einsum("ib,ib->b", w, dp)) * w
    return pos, theta, e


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


def _solve_spd6(A: np.ndarray, e: np.ndarray) -> np.ndarray:
    """``A^-1 e`` for symmetric positive definite ``A (n, n, B)``, ``e (n, B)``: batch-last Cholesky.

    Rows whose factorisation breaks down (a pivot <= 0, e.g. a tiny damping at a singularity) go to
    ``np.linalg.solve``.
    """
    n, B = e.shape
    L, d, inv_d = _cholesky(A)
    y = np.empty((n, B))
    with np.errstate(invalid="ignore"):
        for j in range(n):  # L y = e
            if j:
                np.subtract(e[j], np.einsum("kb,kb->b", L[j, :j], y[:j]), out=y[j])
            else:
                y[0] = e[0]
            y[j] *= inv_d[j]
        for j in range(n - 1, -1, -1):  # L^T x = y
            if j + 1 < n:
                y[j] -= np.einsum("kb,kb->b", L[j + 1:, j], y[j + 1:])
            y[j] *= inv_d[j]
    bad = ~(d > 0).all(axis=0)
    if bad.any():
        y[:, bad] = np.linalg.solve(A[..., bad].transpose(2, 0, 1), e[:, bad].T[..., None])[..., 0].T
    return y


class _Sink:
    """Where each row's final state goes: columns of batch-last arrays."""

    def __init__(self, nq: int, M: int) -> None:
        self.q = np.empty((nq, M))
        self.pos, self.rot = np.empty(M), np.empty(M)

    def put(self, cols, rows, q, pos, rot) -> None:
        """Store ``rows`` of the batch (an index array or a mask) in columns ``cols``."""
        self.q[:, cols], self.pos[cols], self.rot[cols] = q[:, rows], pos[rows], rot[rows]


def _dls(kin, qT, R_des, p_des, iters, cfg: IKConfig, lower, upper, sink: _Sink, cols) -> None:
    """Iterate damped least squares on a batch-last batch ``qT (nq, B)`` towards ``R_des (3,3,B)``,
    ``p_des (3,B)``; every row's final q and errors go to ``sink`` columns ``cols (B,)``.

    A row stops as soon as its errors are below ``refine_fraction`` of the tolerances. While most rows
    are still active, the stopped ones only get a zero step (their state is what the sink holds);
    once fewer than ``_COMPACT`` are active, the batch is compacted to them.
    """
    qT = qT.copy()
    pos_goal, rot_goal = cfg.pos_tol_m * cfg.refine_fraction, cfg.rot_tol_rad * cfg.refine_fraction
    live = None  # rows of the current batch not yet stored (None: all)
    lo, hi = lower[:, None], upper[:, None]
    hist = []  # early_exit: normalised errors of the last two iterations
    for it in range(iters + 1):
        F = kin.transforms(qT, batch_last=True)
        E = kin.ee_transform(F)
        J = kin.ee_jacobian_world(F[:, :, :3], F[:, :, 3], E[:, 3])
        pos, rot, e = _world_errors(E, R_des, p_des)
        if it == iters:
            todo = np.zeros(len(pos), dtype=bool)
        else:
            todo = pos > pos_goal
            todo |= rot > rot_goal
            if cfg.early_exit:  # a row that cannot reach its target in the iterations left stops
                err = np.maximum(pos / cfg.pos_tol_m, rot / cfg.rot_tol_rad)
                if len(hist) == 2:
                    rate = np.minimum(err / np.maximum(hist[0], 1e-300), 1.0)  # per two iterations
                    todo &= ~((err > _STALL_ERROR) & (rate > _STALL_RATE) & (err * rate ** ((iters - it) / 2) > 1.0))
                hist = [hist[-1], err] if hist else [err]
        done = ~todo if live is None else live & ~todo
        if done.any():
            sink.put(cols[done], done, qT, pos, rot)
        n_todo = int(np.count_nonzero(todo))
        if not n_todo:
            return
        live = todo
        if n_todo < _COMPACT * len(todo):
            idx = np.flatnonzero(todo)
            qT, R_des, p_des, cols, J, e = qT[:, idx], R_des[..., idx], p_des[:, idx], cols[idx], J[..., idx], e[:, idx]
            hist = [h[idx] for h in hist]
            live = None
        if qT.shape[1] <= _SMALL_BATCH:  # LAPACK per row beats the ~100 numpy calls of the Cholesky
            A = np.einsum("kib,lib->bkl", J, J)  # (b, 6, 6) J J^T
            A[:, _DIAG6[0], _DIAG6[1]] += cfg.damping
            y = np.linalg.solve(A, e.T[..., None])[..., 0].T
        else:
            A = np.einsum("kib,lib->klb", J, J)  # (6, 6, b)
            A[_DIAG6] += cfg.damping
            y = _solve_spd6(A, e)
        dq = np.einsum("kib,kb->ib", J, y)  # (nq, b)
        scale = np.abs(dq).max(axis=0)
        np.maximum(scale, 1e-12, out=scale)
        np.divide(cfg.max_step_rad, scale, out=scale)
        np.minimum(scale, 1.0, out=scale)
        if live is not None:
            scale *= live  # stopped rows keep their q
        dq *= scale
        qT += dq
        np.clip(qT, lo, hi, out=qT)


# early_exit's stall rule: a row whose error (the larger of pos / pos_tol and rot / rot_tol) is above
# _STALL_ERROR, shrinks by less than 1 - _STALL_RATE over the last two iterations (a row oscillating out of
# reach: ~0) and would still be above the tolerance after the iterations left at that rate stops there, not
# converged. (A rate of 0.6 over two iterations can still accelerate into convergence: one of 2,756 dataset
# paths did, so such rows go on.)
_STALL_ERROR = 4.0
_STALL_RATE = 0.8
_SMALL_BATCH = 256
_FILL_BLOCK = 2048
_COMPACT = 0.75  # compact the batch once fewer than this fraction of its rows is still iterating
_DIAG6 = (np.arange(6), np.arange(6))


@dataclass(frozen=True)
class _BatchSolution:
    """Arrays of ``_solve_batch``: q ``(N, T, nq)``, errors ``(N, T)``, status ``(N, T)`` int8 and the
    joint steps ``|q[t] - q[t-1]|_inf`` ``(N, T)`` (``q[-1]`` = q_start)."""

    q: np.ndarray
    pos_err: np.ndarray
    rot_err: np.ndarray
    status: np.ndarray
    steps: np.ndarray


def _solve_batch(robot: Robot, X: np.ndarray, q0: np.ndarray, config: IKConfig) -> _BatchSolution:
    """``solve_batch_ik`` on arrays: ``X (N, T, 8)`` validated, ``q0 (N, nq)``."""
    N, T = X.shape[:2]
    nq = robot.nq
    kin = batch_kinematics(robot)
    lo, hi = robot.q_lower, robot.q_upper
    sink = _Sink(nq, N * T)
    R_des, p_des = targets_from_trajectories(X)  # (N, T, 3, 3), (N, T, 3)
    R_des = R_des.transpose(2, 3, 0, 1)  # (3, 3, N, T)
    p_des = p_des.transpose(2, 0, 1)  # (3, N, T)
    keys = list(range(0, T, config.keyframe_stride))
    if keys[-1] != T - 1:
        keys.append(T - 1)
    col0 = np.arange(N) * T  # sink column of waypoint 0 of each candidate
    q_prev = np.clip(q0, lo, hi).T.copy()  # (nq, N)
    live = np.arange(N)  # paths still being solved (all of them unless early_exit drops failed ones)
    stop_key = np.full(N, len(keys))  # early_exit: index of the keyframe after which a path was dropped
    for k, t in enumerate(keys):
        # Warm start from the previous keyframe's solution. (A linear prediction from the last two
        # keyframes saves iterations but carries the joints along the null space while the target
        # stands still, e.g. while the gripper closes: joint 2 drifted 0.7 rad over a dwell.)
        iters = config.max_iters_first if k == 0 else config.max_iters
        c = col0[live] + t
        _dls(kin, q_prev[:, live], R_des[:, :, live, t], p_des[:, live, t], iters, config, lo, hi, sink, c)
        if config.early_exit:
            bad = (sink.pos[c] > config.pos_tol_m) | (sink.rot[c] > config.rot_tol_rad)
            if config.keyframe_stride == 1:
                bad |= np.abs(sink.q[:, c] - q_prev[:, live]).max(axis=0) > config.max_joint_jump_rad
        q_prev[:, live] = sink.q[:, c]
        if config.early_exit and bad.any():  # these paths failed here: the rest of them stays unsolved
            stop_key[live[bad]] = k
            live = live[~bad]
            if not live.size:
                break
    fill = np.setdiff1d(np.arange(T), keys)
    keys_a = np.asarray(keys)
    if config.early_exit and (stop_key < len(keys)).any():
        # a dropped path: every waypoint after the keyframe where it failed is unsolved, held at that solution
        for n in np.flatnonzero(stop_key < len(keys)):
            t_stop = keys_a[stop_key[n]]
            rest = np.arange(t_stop + 1, T)
            cols = col0[n] + rest
            sink.q[:, cols] = sink.q[:, [col0[n] + t_stop]]
            sink.pos[cols], sink.rot[cols] = np.inf, np.inf
        t_last = np.where(stop_key < len(keys), keys_a[np.minimum(stop_key, len(keys) - 1)], T)  # (N,)
    else:
        t_last = None
    if fill.size:
        right = np.searchsorted(keys_a, fill)  # keyframe index after each filled waypoint
        t0, t1 = keys_a[right - 1], keys_a[right]
        w = (fill - t0) / (t1 - t0)  # (F,)
        qa = sink.q[:, col0[:, None] + t0]  # (nq, N, F)
        qb = sink.q[:, col0[:, None] + t1]
        guess = (1 - w) * qa + w * qb  # (nq, N, F)
        F = fill.size
        guess, R_f, p_f = guess.reshape(nq, N * F), R_des[:, :, :, fill].reshape(3, 3, N * F), p_des[:, :, fill].reshape(3, N * F)
        cols = (col0[:, None] + fill).ravel()
        if t_last is not None:  # only the waypoints before each path's failure
            keep = (fill[None, :] < t_last[:, None]).ravel()
            guess, R_f, p_f, cols = guess[:, keep], R_f[..., keep], p_f[:, keep], cols[keep]
        n_rows = len(cols)
        n_blocks = max(1, round(n_rows / _FILL_BLOCK))  # independent rows: blocks that stay in cache
        for sl in np.array_split(np.arange(n_rows), n_blocks):
            if not sl.size:
                continue
            sl = slice(sl[0], sl[-1] + 1)
            _dls(kin, guess[:, sl], R_f[..., sl], p_f[:, sl], config.max_iters, config, lo, hi, sink, cols[sl])
    q = sink.q.T.reshape(N, T, nq)
    pos_err, rot_err = sink.pos.reshape(N, T), sink.rot.reshape(N, T)
    ok = (pos_err <= config.pos_tol_m) & (rot_err <= config.rot_tol_rad)
    status = np.where(ok, IKStatus.CONVERGED, IKStatus.NOT_CONVERGED).astype(np.int8)
    steps = np.empty((N, T))
    d = np.empty((N, T, nq))
    np.subtract(q[:, 1:], q[:, :-1], out=d[:, 1:])
    np.subtract(q[:, 0], q0, out=d[:, 0])
    np.abs(d, out=d)
    d.max(axis=2, out=steps)
    return _BatchSolution(q, pos_err, rot_err, status, steps)


def solve_batch_ik(robot: Robot, trajectories: np.ndarray, q_start: np.ndarray,
                   config: IKConfig = IKConfig()) -> list[PathIKResult]:
    """IK of N paths of equal length at once: ``trajectories (N, T, 8)``, ``q_start (nq,)`` or ``(N, nq)``."""
    X = np.asarray(trajectories, dtype=np.float64)
    N = X.shape[0]
    q0 = np.broadcast_to(np.asarray(q_start, dtype=np.float64), (N, robot.nq)).copy()
    sol = _solve_batch(robot, X, q0, config)
    jump_index = sol.steps.argmax(axis=1)
    jump = sol.steps[np.arange(N), jump_index]
    return [
        PathIKResult(sol.q[n], sol.pos_err[n], sol.rot_err[n], sol.status[n], float(jump[n]), int(jump_index[n]),
                     bool(jump[n] <= config.max_joint_jump_rad))
        for n in range(N)
    ]


def solve_path_ik(robot: Robot, trajectory: np.ndarray, q_start: np.ndarray, *,
                  config: IKConfig = IKConfig()) -> PathIKResult:
    """Joint path reaching every waypoint of a ``(T, 8)`` trajectory, warm-started from ``q_start (nq,)``.

    Raises:
        InvalidTrajectoryError: bad trajectory; InvalidInputError: ``q_start`` of the wrong size or NaN.
    """
    X = validate_trajectory(trajectory)
    q0 = robot.validate_q(q_start, name="q_start")
    return solve_batch_ik(robot, X[None], q0, config)[0]


def solve_path_ik_reference(robot: Robot, trajectory: np.ndarray, q_start: np.ndarray,
                            config: IKConfig = IKConfig()) -> PathIKResult:
    """One waypoint at a time with Pinocchio calls (``pin.log6``, ``pin.integrate``): the reference."""
    X = validate_trajectory(trajectory)
    model, data, fid = robot.model, robot.data, robot.ee_frame_id
    T = X.shape[0]
    q = np.empty((T, robot.nq))
    pos_err, rot_err = np.empty(T), np.empty(T)
    qc = np.clip(robot.validate_q(q_start, name="q_start"), robot.q_lower, robot.q_upper)
    for t in range(T):
        oMdes = pin.XYZQUATToSE3(X[t, :7])
        iters = config.max_iters_first if t == 0 else config.max_iters
        for it in range(iters + 1):
            pin.framesForwardKinematics(model, data, qc)
            iMd = data.oMf[fid].actInv(oMdes)
            pos_err[t] = np.linalg.norm(oMdes.translation - data.oMf[fid].translation)
            rot_err[t] = np.linalg.norm(pin.log3(iMd.rotation))
            if it == iters or (pos_err[t] <= config.pos_tol_m * config.refine_fraction
                               and rot_err[t] <= config.rot_tol_rad * config.refine_fraction):
                break
            J = pin.computeFrameJacobian(model, data, qc, fid, pin.LOCAL)  # (6, nq)
            dq = J.T @ np.linalg.solve(J @ J.T + config.damping * np.eye(6), pin.log6(iMd).vector)
            dq *= min(1.0, config.max_step_rad / max(np.abs(dq).max(), 1e-12))
            qc = np.clip(pin.integrate(model, qc, dq), robot.q_lower, robot.q_upper)
        q[t] = qc
    ok = (pos_err <= config.pos_tol_m) & (rot_err <= config.rot_tol_rad)
    status = np.where(ok, IKStatus.CONVERGED, IKStatus.NOT_CONVERGED).astype(np.int8)
    steps = np.abs(np.diff(np.vstack([q_start, q]), axis=0)).max(axis=1)
    j = int(steps.argmax())
    return PathIKResult(q, pos_err, rot_err, status, float(steps[j]), j, bool(steps[j] <= config.max_joint_jump_rad))
