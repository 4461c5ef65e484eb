"""Warm-started damped-least-squares IK along end-effector paths, vectorised over candidates.

For each waypoint with desired placement ``oMdes`` the solver iterates (Pinocchio's
``examples/inverse-kinematics.py``, on the manifold, body-frame error):

    err = log6(oMf(q)^-1 oMdes)                      (6,)   [m, rad]
    dq  = J^T (J J^T + lambda I)^-1 err               J = frame Jacobian in LOCAL, (6, nq)
    q  <- clip(integrate(q, alpha dq), q_lower, q_upper)   alpha caps |dq|_inf at max_step_rad

For 1-DoF joints ``pin.integrate(q, v) = q + v``, which is what the batch applies.

Warm start along the path: keyframes every ``keyframe_stride`` waypoints are solved in order
(each from the previous keyframe's solution plus a linear prediction), then the waypoints between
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
from reranker.kinematics import BatchKinematics, log6, rotation_angle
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


def _kinematics(robot: Robot) -> BatchKinematics:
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
    """Errors at ``q (B, nq)``: pos [m] (B,), rot [rad] (B,), body error (B, 6), LOCAL Jacobian (B, 6, nq)."""
    R, p, J = kin.ee_pose_and_jacobian(q)  # (B,3,3) (B,3) (B,6,nq) world-aligned
    Rt = np.swapaxes(R, 1, 2)
    dp = p_des - p  # (B, 3)
    R_err = Rt @ R_des  # (B, 3, 3) = R^T R_des
    err = log6(R_err, np.einsum("bij,bj->bi", Rt, dp))  # (B, 6) log6(oMf^-1 oMdes)
    J_local = np.concatenate([Rt @ J[:, :3], Rt @ J[:, 3:]], axis=1)  # (B, 6, nq)
    return np.linalg.norm(dp, axis=1), rotation_angle(R_err), err, J_local


def _dls(kin, q, R_des, p_des, iters, cfg: IKConfig, lower, upper):
    """Iterate damped least squares on the batch; return q, pos_err, rot_err (all rows)."""
    q = q.copy()
    pos_goal, rot_goal = cfg.pos_tol_m * cfg.refine_fraction, cfg.rot_tol_rad * cfg.refine_fraction
    pos_err = np.full(len(q), np.inf)
    rot_err = np.full(len(q), np.inf)
    active = np.arange(len(q))
    eye6 = cfg.damping * np.eye(6)
    for it in range(iters + 1):
        pe, re, err, J = _pose_errors(kin, q[active], R_des[active], p_des[active])
        pos_err[active], rot_err[active] = pe, re
        todo = (pe > pos_goal) | (re > rot_goal)
        if it == iters or not todo.any():
            break
        active, err, J = active[todo], err[todo], J[todo]
        A = J @ np.swapaxes(J, 1, 2) + eye6  # (b, 6, 6) J J^T + lambda I
        dq = np.einsum("bji,bj->bi", J, np.linalg.solve(A, err[..., None])[..., 0])  # (b, nq)
        step = np.abs(dq).max(axis=1, keepdims=True)
        dq *= np.minimum(1.0, cfg.max_step_rad / np.maximum(step, 1e-12))
        q[active] = np.clip(q[active] + dq, lower, upper)
    return q, pos_err, rot_err


def solve_batch_ik(robot: Robot, trajectories: np.ndarray, q_start: np.ndarray,
                   config: IKConfig = IKConfig()) -> list[PathIKResult]:
    """IK of N paths of equal length at once: ``trajectories (N, T, 8)``, ``q_start (nq,)`` or ``(N, nq)``."""
    X = np.asarray(trajectories, dtype=np.float64)
    N, T = X.shape[:2]
    q0 = np.broadcast_to(np.asarray(q_start, dtype=np.float64), (N, robot.nq)).copy()
    kin = _kinematics(robot)
    lo, hi = robot.q_lower, robot.q_upper
    R_des, p_des = targets_from_trajectories(X)  # (N, T, 3, 3), (N, T, 3)
    q = np.empty((N, T, robot.nq))
    pos_err, rot_err = np.empty((N, T)), np.empty((N, T))
    keys = list(range(0, T, config.keyframe_stride))
    if keys[-1] != T - 1:
        keys.append(T - 1)
    q_prev = np.clip(q0, lo, hi)
    for k, t in enumerate(keys):
        # Warm start from the previous keyframe's solution. (A linear prediction from the last two
        # keyframes saves iterations but carries the joints along the null space while the target
        # stands still, e.g. while the gripper closes: joint 2 drifted 0.7 rad over a dwell.)
        guess = q_prev
        iters = config.max_iters_first if k == 0 else config.max_iters
        q[:, t], pos_err[:, t], rot_err[:, t] = _dls(kin, guess, R_des[:, t], p_des[:, t], iters, config, lo, hi)
        q_prev = q[:, t]
    fill = np.setdiff1d(np.arange(T), keys)
    if fill.size:
        right = np.searchsorted(keys, fill)  # keyframe index after each filled waypoint
        t0, t1 = np.asarray(keys)[right - 1], np.asarray(keys)[right]
        w = ((fill - t0) / (t1 - t0))[None, :, None]
        guess = (1 - w) * q[:, t0] + w * q[:, t1]  # (N, F, nq)
        F = fill.size
        qf, pe, re = _dls(kin, guess.reshape(N * F, -1), R_des[:, fill].reshape(N * F, 3, 3),
                          p_des[:, fill].reshape(N * F, 3), config.max_iters, config, lo, hi)
        q[:, fill], pos_err[:, fill], rot_err[:, fill] = qf.reshape(N, F, -1), pe.reshape(N, F), re.reshape(N, F)
    ok = (pos_err <= config.pos_tol_m) & (rot_err <= config.rot_tol_rad)
    status = np.where(ok, IKStatus.CONVERGED, IKStatus.NOT_CONVERGED).astype(np.int8)
    steps = np.abs(np.diff(np.concatenate([q0[:, None], q], axis=1), axis=1)).max(axis=2)  # (N, T)
    jump_index = steps.argmax(axis=1)
    return [
        PathIKResult(q[n], pos_err[n], rot_err[n], status[n], float(steps[n, jump_index[n]]), int(jump_index[n]),
                     bool(steps[n, jump_index[n]] <= config.max_joint_jump_rad))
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
