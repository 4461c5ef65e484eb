"""The damped-least-squares iterations of ``reranker.ik`` for one row at a time, compiled with numba.

The vectorised numpy form this kernel replaced (``BatchKinematics.transforms``, a batched pose error, a
batch-last 6x6 solve) paid about a hundred numpy calls per iteration, whatever the batch: 0.6 ms per
iteration on the 64 keyframes of a decision, 25 ms of its 85. Compiled, one row-iteration (forward
kinematics, the world-aligned Jacobian, the pose error, ``J J^T + lambda I``, a 6x6 Cholesky solve and
the capped step) costs well under a microsecond, and the kernel releases the GIL, so the scorer's thread
runs beside it.

Per row (``reranker.ik`` module docstring for the method)::

    for it in 0 .. iters:
        E, J  = forward kinematics and world-aligned Jacobian at q
        pos, rot, e_w = pose error towards (R_des, p_des)       (``_pose_error``)
        stop when it == iters, or pos, rot under refine_fraction of the tolerances,
             or (early_exit) the row stalls (``reranker.ik._STALL_*``)
        dq = J^T (J J^T + lambda I)^-1 e_w,  capped at max_step_rad,  q <- clip(q + dq)

The joint model is the one of ``reranker.kinematics.BatchKinematics`` (serial, 1-DoF joints, every
joint frame re-oriented so that its axis is z): per joint a constant placement ``H_i = [[C_i, t_i], [0,
1]]`` in its parent, then a rotation about (or a translation along) z. ``tests/test_ik.py`` checks the
result against the numpy batch and Pinocchio.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from reranker.angles import NEAR_PI, SMALL_ANGLE  # compile-time constants of the kernel


@njit(cache=True, nogil=True)
def _fk_jacobian(q, parents, H, prismatic, ee_joint, H_ee, moves_ee, F, R, p, J):
    """Joint frames into ``F (nj+1, 3, 4)``; ee rotation ``R (3, 3)`` and position ``p (3,)``; world-aligned
    Jacobian ``J (6, nq)`` (zero columns for joints that do not move the ee)."""
    nj = parents.shape[0]
    for i in range(nj):
        par = parents[i]
        Hi = H[i]
        for k in range(3):  # [R_i | p_i] = [R_par | p_par] @ H_i
            for c in range(4):
                F[i + 1, k, c] = (F[par, k, 0] * Hi[0, c] + F[par, k, 1] * Hi[1, c] + F[par, k, 2] * Hi[2, c]
                                  + F[par, k, 3] * Hi[3, c])
        if prismatic[i]:
            for k in range(3):
                F[i + 1, k, 3] += F[i + 1, k, 2] * q[i]
        else:  # [x0 x1 x2 p] @ Rz(q): (c x0 + s x1, c x1 - s x0, x2, p)
            cq, sq = np.cos(q[i]), np.sin(q[i])
            for k in range(3):
                x0, x1 = F[i + 1, k, 0], F[i + 1, k, 1]
                F[i + 1, k, 0] = cq * x0 + sq * x1
                F[i + 1, k, 1] = cq * x1 - sq * x0
    for k in range(3):
        for c in range(3):
            R[k, c] = F[ee_joint, k, 0] * H_ee[0, c] + F[ee_joint, k, 1] * H_ee[1, c] + F[ee_joint, k, 2] * H_ee[2, c]
        p[k] = (F[ee_joint, k, 0] * H_ee[0, 3] + F[ee_joint, k, 1] * H_ee[1, 3] + F[ee_joint, k, 2] * H_ee[2, 3]
                + F[ee_joint, k, 3])
    for i in range(nj):
        if not moves_ee[i]:
            for k in range(6):
                J[k, i] = 0.0
            continue
        w0, w1, w2 = F[i + 1, 0, 2], F[i + 1, 1, 2], F[i + 1, 2, 2]  # joint axis (z of frame i')
        if prismatic[i]:
            J[0, i], J[1, i], J[2, i] = w0, w1, w2
            J[3, i], J[4, i], J[5, i] = 0.0, 0.0, 0.0
        else:
            r0, r1, r2 = p[0] - F[i + 1, 0, 3], p[1] - F[i + 1, 1, 3], p[2] - F[i + 1, 2, 3]
            J[0, i] = w1 * r2 - w2 * r1
            J[1, i] = w2 * r0 - w0 * r2
            J[2, i] = w0 * r1 - w1 * r0
            J[3, i], J[4, i], J[5, i] = w0, w1, w2


@njit(cache=True, nogil=True)
def _pose_error(R, p, R_des, p_des, e, M):
    """The world-aligned pose error of one row, ``reranker.kinematics.log6`` of the step (R_des R^T, p_des - p)
    written out: returns (pos [m], rot [rad]) and fills ``e (6,)``; ``M (3, 3)`` is scratch (R_des R^T)."""
    dp0, dp1, dp2 = p_des[0] - p[0], p_des[1] - p[1], p_des[2] - p[2]
    pos = np.sqrt(dp0 * dp0 + dp1 * dp1 + dp2 * dp2)
    for i in range(3):
        for j in range(3):
            M[i, j] = R_des[i, 0] * R[j, 0] + R_des[i, 1] * R[j, 1] + R_des[i, 2] * R[j, 2]
    cos = (M[0, 0] + M[1, 1] + M[2, 2] - 1.0) * 0.5
    cos = min(max(cos, -1.0), 1.0)
    theta = np.arccos(cos)
    w0, w1, w2 = M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]  # vee(M - M^T)
    s = np.sin(theta)
    t2 = theta * theta
    if theta < SMALL_ANGLE:
        scale = 0.5 + t2 / 12.0
    else:
        scale = theta / (2.0 * s)
    if theta > np.pi - NEAR_PI:  # the axis from the symmetric part (reranker.kinematics.log3)
        k = 0
        for i in range(1, 3):
            if M[i, i] > M[k, k]:
                k = i
        a = np.empty(3)
        for i in range(3):
            a[i] = 0.5 * (M[k, i] + M[i, k]) + (1.0 if i == k else 0.0)
        n = np.sqrt(max(a[k], 1e-12))
        a /= n
        a /= np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
        sign = -1.0 if a[0] * w0 + a[1] * w1 + a[2] * w2 < 0.0 else 1.0
        w0, w1, w2 = sign * theta * a[0], sign * theta * a[1], sign * theta * a[2]
    else:
        w0, w1, w2 = w0 * scale, w1 * scale, w2 * scale
    if theta < 1e-2:
        c = 1.0 / 12.0 + t2 * (1.0 / 720.0 + t2 / 30240.0)
    else:
        c = (1.0 - theta * s / (2.0 * (1.0 - cos))) / t2
    # v = dp (1 - c |w|^2) - (w x dp) / 2 + c (w . dp) w
    ww, wd = w0 * w0 + w1 * w1 + w2 * w2, w0 * dp0 + w1 * dp1 + w2 * dp2
    f = 1.0 - c * ww
    e[0] = dp0 * f - 0.5 * (w1 * dp2 - w2 * dp1) + c * wd * w0
    e[1] = dp1 * f - 0.5 * (w2 * dp0 - w0 * dp2) + c * wd * w1
    e[2] = dp2 * f - 0.5 * (w0 * dp1 - w1 * dp0) + c * wd * w2
    e[3], e[4], e[5] = w0, w1, w2
    return pos, theta


@njit(cache=True, nogil=True)
def _dls_step(J, e, damping, max_step, dq, A, L, y):
    """``dq = J^T (J J^T + damping I)^-1 e``, capped at ``|dq|_inf <= max_step`` (a 6x6 Cholesky solve;
    ``np.linalg.solve`` if a pivot is not positive). ``A``, ``L`` (6, 6) and ``y`` (6,) are scratch, passed in so
    that an iteration allocates nothing (every entry the solve reads it writes first)."""
    n = J.shape[1]
    for i in range(6):
        for j in range(i + 1):
            acc = 0.0
            for k in range(n):
                acc += J[i, k] * J[j, k]
            A[i, j] = acc
            A[j, i] = acc
        A[i, i] += damping
    ok = True
    for j in range(6):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            ok = False
            break
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, 6):
            acc = A[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / L[j, j]
    if ok:
        for i in range(6):  # L z = e
            acc = e[i]
            for k in range(i):
                acc -= L[i, k] * y[k]
            y[i] = acc / L[i, i]
        for i in range(5, -1, -1):  # L^T y = z
            acc = y[i]
            for k in range(i + 1, 6):
                acc -= L[k, i] * y[k]
            y[i] = acc / L[i, i]
    else:
        y[:] = np.linalg.solve(A, e.copy())
    big = 0.0
    for k in range(n):
        acc = 0.0
        for i in range(6):
            acc += J[i, k] * y[i]
        dq[k] = acc
        big = max(big, abs(acc))
    scale = min(1.0, max_step / max(big, 1e-12))
    for k in range(n):
        dq[k] *= scale


@njit(cache=True, nogil=True)
def dls_rows(qT, R_des, p_des, iters, pos_tol, rot_tol, refine_fraction, damping, max_step, lower, upper,
             early_exit, stall_error, stall_rate, parents, H, prismatic, ee_joint, H_ee, moves_ee,
             out_q, out_pos, out_rot):
    """Iterate every row of the batch-last ``qT (nq, B)`` towards ``R_des (3, 3, B)``, ``p_des (3, B)``;
    its final q and errors go to ``out_q (nq, B)``, ``out_pos (B,)``, ``out_rot (B,)``."""
    nq, B = qT.shape
    nj = parents.shape[0]
    F = np.zeros((nj + 1, 3, 4))
    F[0, 0, 0], F[0, 1, 1], F[0, 2, 2] = 1.0, 1.0, 1.0  # the universe frame
    R, p, J, e, dq = np.empty((3, 3)), np.empty(3), np.empty((6, nq)), np.empty(6), np.empty(nq)
    Rd, pd, q = np.empty((3, 3)), np.empty(3), np.empty(nq)
    A, L, y, M = np.empty((6, 6)), np.empty((6, 6)), np.empty(6), np.empty((3, 3))  # scratch of the steps
    pos_goal, rot_goal = pos_tol * refine_fraction, rot_tol * refine_fraction
    for b in range(B):
        for k in range(nq):
            q[k] = qT[k, b]
        for i in range(3):
            pd[i] = p_des[i, b]
            for j in range(3):
                Rd[i, j] = R_des[i, j, b]
        n_hist, h0, h1 = 0, 0.0, 0.0  # early_exit: errors of the last two iterations
        for it in range(iters + 1):
            _fk_jacobian(q, parents, H, prismatic, ee_joint, H_ee, moves_ee, F, R, p, J)
            pos, rot = _pose_error(R, p, Rd, pd, e, M)
            if it == iters:
                break
            todo = pos > pos_goal or rot > rot_goal
            if early_exit:
                err = max(pos / pos_tol, rot / rot_tol)
                if n_hist == 2:
                    rate = min(err / max(h0, 1e-300), 1.0)  # per two iterations
                    if err > stall_error and rate > stall_rate and err * rate ** ((iters - it) / 2) > 1.0:
                        todo = False
                if n_hist == 0:
                    h1, n_hist = err, 1
                else:
                    h0, h1, n_hist = h1, err, 2
            if not todo:
                break
            _dls_step(J, e, damping, max_step, dq, A, L, y)
            for k in range(nq):
                q[k] = min(max(q[k] + dq[k], lower[k]), upper[k])
        for k in range(nq):
            out_q[k, b] = q[k]
        out_pos[b], out_rot[b] = pos, rot


@njit(cache=True, nogil=True)
def joint_frames(qT, parents, H, prismatic, F):
    """``BatchKinematics.transforms`` compiled: the aligned joint frames of every column of ``qT (nq, B)`` into
    ``F (nj+1, 3, 4, B)`` (index 0 = universe), the forward kinematics of ``_fk_jacobian`` column by column (the
    batch innermost, as the array lies). Equal to the numpy form to float rounding (tests/test_ik.py)."""
    nj = parents.shape[0]
    B = qT.shape[1]
    for k in range(3):
        for c in range(4):
            v = 1.0 if k == c else 0.0
            for b in range(B):
                F[0, k, c, b] = v
    for i in range(nj):
        par = parents[i]
        Hi = H[i]
        for b in range(B):
            for k in range(3):  # [R_i | p_i] = [R_par | p_par] @ H_i
                f0, f1, f2, f3 = F[par, k, 0, b], F[par, k, 1, b], F[par, k, 2, b], F[par, k, 3, b]
                for c in range(4):
                    F[i + 1, k, c, b] = f0 * Hi[0, c] + f1 * Hi[1, c] + f2 * Hi[2, c] + f3 * Hi[3, c]
            if prismatic[i]:
                for k in range(3):
                    F[i + 1, k, 3, b] += F[i + 1, k, 2, b] * qT[i, b]
            else:  # [x0 x1 x2 p] @ Rz(q): (c x0 + s x1, c x1 - s x0, x2, p)
                cq, sq = np.cos(qT[i, b]), np.sin(qT[i, b])
                for k in range(3):
                    x0, x1 = F[i + 1, k, 0, b], F[i + 1, k, 1, b]
                    F[i + 1, k, 0, b] = cq * x0 + sq * x1
                    F[i + 1, k, 1, b] = cq * x1 - sq * x0
