"""Warm-started damped-least-squares IK along end-effector paths, vectorised over candidates.

For each waypoint with desired placement ``oMdes`` the solver iterates (Pinocchio's
``examples/inverse-kinematics.py``, on the manifold, body-frame error):

    err = log6(oMf(q)^-1 oMdes)                      (6,)   [m, rad]
    dq  = J^T (J J^T + lambda I)^-1 err               J = frame Jacobian in LOCAL, (6, nq)
    q  <- clip(integrate(q, alpha dq), q_lower, q_upper)   alpha caps |dq|_inf at max_step_rad

For 1-DoF joints ``pin.integrate(q, v) = q + v``, which is what the solver applies. It works in
world axes: the step is the same with the error rotated into the world and the world-aligned Jacobian
(``diag(R, R) e``; ``J_l^T (J_l J_l^T + lambda I)^-1 e = J_w^T (J_w J_w^T + lambda I)^-1 e_w``), and
``J J^T + lambda I`` is solved by a 6x6 Cholesky factorisation. The iterations of each row run in a
compiled kernel (``reranker.ik_kernel``, numba): the numpy form of the same loop paid about a hundred
numpy calls per iteration whatever the batch, half of a 64-candidate feasibility check. Rows stop as
soon as they converge.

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


def targets_from_trajectories(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(..., 8)`` rows -> ``R_base_des (..., 3, 3)`` and ``p_base_des (..., 3)`` [m]."""
    qx, qy, qz, qw = (X[..., QUAT][..., k] for k in range(4))
    R = np.stack([
        np.stack([1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)], -1),
        np.stack([2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)], -1),
        np.stack([2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)], -1),
    ], -2)
    return R, X[..., POS].copy()


class _Sink:
    """Where each row's final state goes: columns of batch-last arrays."""

    def __init__(self, nq: int, M: int) -> None:
        self.q = np.empty((nq, M))
        self.pos, self.rot = np.empty(M), np.empty(M)


def _dls(kin, qT, R_des, p_des, iters, cfg: IKConfig, lower, upper, sink: _Sink, cols) -> None:
    """Iterate damped least squares on a batch-last batch ``qT (nq, B)`` towards ``R_des (3,3,B)``,
    ``p_des (3,B)``; every row's final q and errors go to ``sink`` columns ``cols (B,)``.

    Each row stops as soon as its errors are below ``refine_fraction`` of the tolerances (or, with
    ``early_exit``, when it stalls). The iterations run in ``reranker.ik_kernel.dls_rows``, compiled.
    """
    # the numba kernel is imported (and compiled) on first use: importing reranker.ik loads no numba
    from reranker.ik_kernel import dls_rows

    B = qT.shape[1]
    out_q, out_pos, out_rot = np.empty((qT.shape[0], B)), np.empty(B), np.empty(B)
    dls_rows(np.ascontiguousarray(qT, dtype=np.float64), np.ascontiguousarray(R_des, dtype=np.float64),
             np.ascontiguousarray(p_des, dtype=np.float64), int(iters), cfg.pos_tol_m, cfg.rot_tol_rad,
             cfg.refine_fraction, cfg.damping, cfg.max_step_rad, np.ascontiguousarray(lower, dtype=np.float64),
             np.ascontiguousarray(upper, dtype=np.float64), bool(cfg.early_exit), _STALL_ERROR, _STALL_RATE,
             *kin.kernel_arrays, out_q, out_pos, out_rot)
    sink.q[:, cols], sink.pos[cols], sink.rot[cols] = out_q, out_pos, out_rot


# early_exit's stall rule: a row whose error (the larger of pos / pos_tol and rot / rot_tol) is above
# _STALL_ERROR, shrinks by less than 1 - _STALL_RATE over the last two iterations (a row oscillating out of
# reach: ~0) and would still be above the tolerance after the iterations left at that rate stops there, not
# converged. (A rate of 0.6 over two iterations can still accelerate into convergence: one of 2,756 dataset
# paths did, so such rows go on.)
_STALL_ERROR = 4.0
_STALL_RATE = 0.8
_FILL_BLOCK = 2048


@dataclass(frozen=True)
class BatchSolution:
    """Arrays of ``solve_batch_arrays``: q ``(N, T, nq)``, errors ``(N, T)``, status ``(N, T)`` int8 and the
    joint steps ``|q[t] - q[t-1]|_inf`` ``(N, T)`` (``q[-1]`` = q_start)."""

    q: np.ndarray
    pos_err: np.ndarray
    rot_err: np.ndarray
    status: np.ndarray
    steps: np.ndarray


def solve_batch_arrays(robot: Robot, X: np.ndarray, q0: np.ndarray, config: IKConfig) -> BatchSolution:
    """``solve_batch_ik`` on arrays, for callers that validated them (the feasibility checker): ``X (N, T, 8)``,
    ``q0 (N, nq)``; the solution as arrays, not one ``PathIKResult`` per path."""
    N, T = X.shape[:2]
    nq = robot.nq
    kin = robot.kinematics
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
        F = fill.size
        guess = ((1 - w) * qa + w * qb).reshape(nq, N * F)  # (nq, N F): the waypoints interpolated
        R_f: np.ndarray = R_des[:, :, :, fill].reshape(3, 3, N * F)  # (3, 3, N F)
        p_f: np.ndarray = p_des[:, :, fill].reshape(3, N * F)  # (3, N F)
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
    return BatchSolution(q, pos_err, rot_err, status, steps)


def solve_batch_ik(robot: Robot, trajectories: np.ndarray, q_start: np.ndarray,
                   config: IKConfig = IKConfig()) -> list[PathIKResult]:
    """IK of N paths of equal length at once: ``trajectories (N, T, 8)``, ``q_start (nq,)`` or ``(N, nq)``."""
    X = np.asarray(trajectories, dtype=np.float64)
    N = X.shape[0]
    q0 = np.broadcast_to(np.asarray(q_start, dtype=np.float64), (N, robot.nq)).copy()
    sol = solve_batch_arrays(robot, X, q0, config)
    jump_index = sol.steps.argmax(axis=1)
    jump = sol.steps[np.arange(N), jump_index]
    return [
        PathIKResult(q=sol.q[n], pos_err=sol.pos_err[n], rot_err=sol.rot_err[n], status=sol.status[n],
                     max_joint_jump=float(jump[n]), jump_index=int(jump_index[n]),
                     jump_ok=bool(jump[n] <= config.max_joint_jump_rad))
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
    return PathIKResult(q=q, pos_err=pos_err, rot_err=rot_err, status=status, max_joint_jump=float(steps[j]),
                        jump_index=j, jump_ok=bool(steps[j] <= config.max_joint_jump_rad))
