"""Batched forward kinematics, frame Jacobian and SE(3) logarithm in numpy, for B configurations at once.

Pinocchio costs about 1 us per call and per configuration; the feasibility checker needs
kinematics for N x T = 4096 configurations, so it evaluates the same recursion vectorised over
the batch. The recursion is Pinocchio's, for serial models of 1-DoF joints (revolute or
prismatic about a fixed axis):

    oMi = oM_parent(i) * M_i * exp(S_i q_i),   S_i = (0, a_i) revolute or (a_i, 0) prismatic

``transforms`` keeps the frames as one batch-last ``(nj+1, 3, 4, B)`` array ``[R | p]``, so that each
joint costs one small gemm (``[R_par | p_par] @ [[C_i, t_i], [0, 1]]``) plus four elementwise ops.

``tests/test_ik.py`` checks every function here against ``pin.framePlacement`` /
``pin.computeFrameJacobian`` / ``pin.log6``.
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin

from reranker.angles import NEAR_PI, SMALL_ANGLE  # the rotation logarithm's thresholds (also the IK kernel's)


def _skew(a: np.ndarray) -> np.ndarray:  # (3,) -> (3, 3)
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _rotation_z_to(a: np.ndarray) -> np.ndarray:
    """A rotation ``Ra`` with ``Ra @ e_z = a`` for a unit axis ``a`` (3,)."""
    z = np.array([0.0, 0.0, 1.0])
    if abs(a @ z) > 1.0 - 1e-12:
        return np.eye(3) if a @ z > 0 else np.diag([1.0, -1.0, -1.0])
    k = np.cross(z, a)
    angle = np.arctan2(np.linalg.norm(k), a @ z)
    K = _skew(k / np.linalg.norm(k))
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


class BatchKinematics:
    """Vectorised kinematics of a reduced Pinocchio model whose joints are all 1-DoF.

    Joint ``i`` (1-based, as Pinocchio counts; 0 is the universe) drives ``q[..., i - 1]``.
    Internally every joint frame is re-oriented by a constant ``Ra_i`` so that its axis is z
    (frame ``i'`` = ``oMi * Ra_i``); then ``exp(S_i q_i)`` is a rotation about, or a
    translation along, z. Arrays are batch-last, ``(3, 3, B)`` and ``(3, B)``, so that every
    step is a contiguous elementwise op or one small gemm.
    """

    def __init__(self, model: pin.Model, ee_frame_id: int) -> None:
        self.nq = model.nq
        self.nj = model.njoints - 1
        self.parents = [int(model.parents[i]) for i in range(1, model.njoints)]
        data, q0 = model.createData(), pin.neutral(model)
        self.Ra = [np.eye(3)]  # Ra_0 = I for the universe
        self.prismatic = []
        for i in range(1, model.njoints):
            # Motion subspace S_i (6,): joint i's column of its own LOCAL Jacobian.
            S = pin.computeJointJacobian(model, data, q0, i)[:, model.joints[i].idx_v]
            prismatic = bool(np.linalg.norm(S[:3]) > 0.5)
            self.prismatic.append(prismatic)
            self.Ra.append(_rotation_z_to(S[:3] if prismatic else S[3:]))
        # Placement of frame i' in frame parent(i)': (Ra_par^T R0_i Ra_i, Ra_par^T p0_i).
        self.C = [self.Ra[par].T @ model.jointPlacements[i + 1].rotation @ self.Ra[i + 1]
                  for i, par in enumerate(self.parents)]
        self.t = [self.Ra[par].T @ model.jointPlacements[i + 1].translation for i, par in enumerate(self.parents)]
        frame = model.frames[ee_frame_id]
        self.ee_joint = int(frame.parentJoint)
        self.ee_R, self.ee_p = self.local_in_aligned(self.ee_joint, frame.placement)
        # support[j, i]: joint i+1 moves joint j's frame (i+1 is j or one of its ancestors).
        self.support = np.zeros((self.nj + 1, self.nj), dtype=bool)
        for j in range(1, self.nj + 1):
            k = j
            while k > 0:
                self.support[j, k - 1] = True
                k = self.parents[k - 1]
        # stacked constants for ``frames`` / ``ee_jacobian_world``
        self._HT = [self._homogeneous_T(C, t) for C, t in zip(self.C, self.t, strict=True)]
        self._H_ee_T = self._homogeneous_T(self.ee_R, self.ee_p)
        self._H0 = np.hstack([np.eye(3), np.zeros((3, 1))])[:, :, None]  # the universe frame
        self._prismatic_idx = np.flatnonzero(self.prismatic)
        self._off_support = [np.flatnonzero(~row) for row in self.support]

    @functools.cached_property
    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray, np.ndarray]:
        """This model as the plain arrays of the compiled IK kernel (``reranker.ik_kernel.dls_rows``): the
        parents ``(nj,)`` int64, the joint placements ``[[C_i, t_i], [0, 1]]`` ``(nj, 4, 4)``, prismatic
        ``(nj,)`` bool, the end-effector's joint, its placement ``[[R, p], [0, 1]]`` ``(4, 4)`` and that joint's
        support ``(nj,)`` bool."""
        H = np.ascontiguousarray(np.stack([h.T for h in self._HT]))  # (nj, 4, 4)
        return (np.asarray(self.parents, dtype=np.int64), H, np.asarray(self.prismatic, dtype=np.bool_),
                int(self.ee_joint), np.ascontiguousarray(self._H_ee_T.T),
                np.ascontiguousarray(self.support[self.ee_joint]))

    @staticmethod
    def _homogeneous_T(R: np.ndarray, p: np.ndarray) -> np.ndarray:
        """``[[R, p], [0, 1]]^T`` (4, 4): ``matmul`` of it with ``[R_par | p_par] (3, 4, B)`` composes."""
        H = np.eye(4)
        H[:3, :3], H[:3, 3] = R, p
        return np.ascontiguousarray(H.T)

    def local_in_aligned(self, joint: int, jMx: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
        """Express a placement given in Pinocchio's joint frame ``joint`` in the aligned frame ``joint'``."""
        return self.Ra[joint].T @ jMx.rotation, self.Ra[joint].T @ jMx.translation

    def transforms(self, q: np.ndarray, *, batch_last: bool = False) -> np.ndarray:
        """Aligned joint frames ``oMi' = [R | p]`` stacked, ``(nj+1, 3, 4, B)`` (index 0 = universe) [m].

        ``q`` is ``(B, nq)``, or ``(nq, B)`` with ``batch_last``. Per joint one small gemm,
        ``[R_par | p_par] @ [[C_i, t_i], [0, 1]]``, then the rotation about z mixes columns 0 and 1
        (revolute) or the translation moves along column 2 (prismatic).
        """
        q = np.asarray(q, dtype=np.float64)
        qT = q.reshape(self.nq, -1) if batch_last else q.reshape(-1, self.nq).T
        B = qT.shape[1]
        F = np.empty((self.nj + 1, 3, 4, B))
        F[0] = self._H0
        c, s = np.cos(qT), np.sin(qT)  # (nq, B)
        S = np.empty((3, 2, B))
        for i, par in enumerate(self.parents):
            Fi = F[i + 1]
            np.matmul(self._HT[i], F[par], out=Fi)  # Fi[k, :, b] = F_par[k, :, b] @ H_i
            if self.prismatic[i]:
                Fi[:, 3] += Fi[:, 2] * qT[i]
            else:  # [x0 x1 x2 p] @ Rz(q): (c x0 + s x1, c x1 - s x0, x2, p)
                np.multiply(Fi[:, 1::-1], s[i], out=S)  # (s x1, s x0)
                Fi[:, :2] *= c[i]
                Fi[:, 0] += S[:, 0]
                Fi[:, 1] -= S[:, 1]
        return F

    def transforms_compiled(self, q: np.ndarray, *, batch_last: bool = False) -> np.ndarray:
        """``transforms`` by the compiled kernel ``reranker.ik_kernel.joint_frames`` (the same frames to float
        rounding, 1.3-2.5x faster on the feasibility checker's batches); numba is imported on first use."""
        from reranker.ik_kernel import joint_frames

        q = np.asarray(q, dtype=np.float64)
        qT = np.ascontiguousarray(q.reshape(self.nq, -1) if batch_last else q.reshape(-1, self.nq).T)
        parents, H, prismatic = self.kernel_arrays[:3]
        F = np.empty((self.nj + 1, 3, 4, qT.shape[1]))
        joint_frames(qT, parents, H, prismatic, F)
        return F

    def frames(self, q: np.ndarray, *, batch_last: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Aligned joint frames ``oMi'`` stacked: ``R (nj+1, 3, 3, B)``, ``p (nj+1, 3, B)`` [m] (views of
        ``transforms``)."""
        F = self.transforms(q, batch_last=batch_last)
        return F[:, :, :3], F[:, :, 3]

    def ee_transform(self, F: np.ndarray) -> np.ndarray:
        """``T_base_ee = [R | p]`` ``(3, 4, B)`` from the stacked ``transforms``."""
        return np.matmul(self._H_ee_T, F[self.ee_joint])

    def joint_placements(self, q: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Aligned joint frames ``oMi'``: lists (index 0 = universe) of ``(3, 3, B)`` and ``(3, B)`` [m]."""
        R, p = self.frames(q)
        return list(R), list(p)

    @staticmethod
    def compose(R: np.ndarray, p: np.ndarray, R_local: np.ndarray, p_local: np.ndarray):
        """``oMx = oMj * jMx`` for batch-last ``R (3,3,B), p (3,B)`` and a constant local placement."""
        return np.matmul(R_local.T, R), p + np.matmul(p_local, R)

    def ee_placement(self, oR, op) -> tuple[np.ndarray, np.ndarray]:
        """``T_base_ee``, batch-last: rotation ``(3, 3, B)``, translation ``(3, B)`` [m]."""
        return self.compose(oR[self.ee_joint], op[self.ee_joint], self.ee_R, self.ee_p)

    def ee_jacobian_world(self, oR, op, p_ee: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Frame Jacobian in ``LOCAL_WORLD_ALIGNED``, batch-last ``(6, nq, B)``, rows (v [m/s], w [rad/s]).

        Column i of a revolute joint with world axis w_i (z of frame i') at origin p_i:
        ``[w_i x (p_ee - p_i); w_i]``; of a prismatic joint: ``[w_i; 0]``; zero if i does not move the frame.
        ``oR, op`` are the lists of ``joint_placements`` or the stacked arrays of ``frames``.
        """
        B = p_ee.shape[1]
        R = oR if isinstance(oR, np.ndarray) else np.stack(oR)
        p = op if isinstance(op, np.ndarray) else np.stack(op)
        J = np.empty((6, self.nq, B)) if out is None else out
        W = R[1:, :, 2]  # (nj, 3, B) joint axes
        r = p_ee - p[1:]  # (nj, 3, B) joint origin -> ee
        tmp = np.empty((self.nq, B))
        for k, (a, b) in enumerate(((1, 2), (2, 0), (0, 1))):  # (w x r)_k = w_a r_b - w_b r_a
            np.multiply(W[:, a], r[:, b], out=J[k])
            np.multiply(W[:, b], r[:, a], out=tmp)
            J[k] -= tmp
        J[3:] = W.transpose(1, 0, 2)
        if self._prismatic_idx.size:
            J[:3, self._prismatic_idx] = J[3:, self._prismatic_idx]
            J[3:, self._prismatic_idx] = 0.0
        off = self._off_support[self.ee_joint]
        if off.size:
            J[:, off] = 0.0
        return J

    def ee_pose_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Batch-first ``(R (B,3,3), p (B,3), J_lwa (B,6,nq))`` of the end-effector frame."""
        oR, op = self.frames(q)
        R, p = self.ee_placement(oR, op)
        J = self.ee_jacobian_world(oR, op, p)
        return R.transpose(2, 0, 1), p.T, J.transpose(2, 0, 1)


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle [rad] of rotations ``(B, 3, 3)``: ``theta = arccos((tr R - 1) / 2)``, ``(B,)``."""
    return np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) * 0.5, -1.0, 1.0))


def log3(R: np.ndarray) -> np.ndarray:
    """Batched SO(3) logarithm ``(B, 3, 3) -> (B, 3)``: ``w = theta / (2 sin theta) * vee(R - R^T)``."""
    theta = rotation_angle(R)  # (B,)
    vee = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=-1)
    s = np.sin(theta)
    small = theta < SMALL_ANGLE
    scale = np.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * np.where(small, 1.0, s)))
    w = scale[:, None] * vee  # (B, 3)
    near_pi = theta > np.pi - NEAR_PI
    if near_pi.any():  # R ~ 2 a a^T - I: axis from the largest diagonal entry, sign from vee
        Rn = R[near_pi]
        diag = np.diagonal(Rn, axis1=1, axis2=2)  # (b, 3)
        A = 0.5 * (Rn + np.swapaxes(Rn, 1, 2)) + np.eye(3)  # (b, 3, 3) = (1 - cos) a a^T + ...
        k = np.argmax(diag, axis=1)
        a = A[np.arange(len(k)), k] / np.sqrt(np.maximum(A[np.arange(len(k)), k, k], 1e-12))[:, None]
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        sign = np.where(np.sum(a * vee[near_pi], axis=1) < 0.0, -1.0, 1.0)
        w[near_pi] = (sign * theta[near_pi])[:, None] * a
    return w


def log6(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Batched SE(3) logarithm of ``(R (B,3,3), p (B,3))`` as ``(v, w)`` ``(B, 6)``, as ``pin.log6``.

    ``w = log3(R)``, ``v = V(w)^-1 p`` with
    ``V^-1 = I - [w]/2 + (1/theta^2) (1 - theta sin(theta) / (2 (1 - cos theta))) [w]^2``.
    """
    w = log3(R)  # (B, 3)
    theta = np.linalg.norm(w, axis=1)  # (B,)
    small = theta < 1e-4
    th = np.where(small, 1.0, theta)
    c_big = (1.0 - th * np.sin(th) / (2.0 * (1.0 - np.cos(th)))) / th**2
    c = np.where(small, 1.0 / 12.0, c_big)  # (B,) its limit at theta -> 0 is 1/12
    wxp = np.cross(w, p)
    v = p - 0.5 * wxp + c[:, None] * np.cross(w, wxp)
    return np.concatenate([v, w], axis=1)
