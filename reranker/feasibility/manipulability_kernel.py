"""The manipulability of every waypoint, compiled with numba: ``sqrt(det(J J^T))`` straight from the joint frames.

The numpy form (``BatchKinematics.ee_jacobian_world``, ``J J^T`` by einsum, a batch-last Cholesky, in
``checker._manipulability``) materialises a ``(6, nq, B)`` Jacobian and a ``(6, 6, B)`` product for the 4,096
waypoints of a decision, some 5 ms of it; here each column is one loop over the joints. The arithmetic is the
numpy form's written out in the same order (the Jacobian column ``[w x (p_ee - p_i); w]``, the Cholesky pivots
``A_jj - sum_k L_jk^2``, their product), so the values agree with it to rounding (``tests/test_feasibility.py``);
where a pivot is not positive the caller falls back on the numpy form (``np.linalg.det``), as it did.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, inline="always")
def _jacobian(F, b, ee_joint, ee_p, prismatic, moves_ee, J):
    """The world-aligned ee Jacobian ``J (6, nj)`` at column ``b`` (``BatchKinematics.ee_jacobian_world``)."""
    p0 = F[ee_joint, 0, 0, b] * ee_p[0] + F[ee_joint, 0, 1, b] * ee_p[1] + F[ee_joint, 0, 2, b] * ee_p[2] \
        + F[ee_joint, 0, 3, b]
    p1 = F[ee_joint, 1, 0, b] * ee_p[0] + F[ee_joint, 1, 1, b] * ee_p[1] + F[ee_joint, 1, 2, b] * ee_p[2] \
        + F[ee_joint, 1, 3, b]
    p2 = F[ee_joint, 2, 0, b] * ee_p[0] + F[ee_joint, 2, 1, b] * ee_p[1] + F[ee_joint, 2, 2, b] * ee_p[2] \
        + F[ee_joint, 2, 3, b]
    for i in range(prismatic.shape[0]):
        if not moves_ee[i]:
            for k in range(6):
                J[k, i] = 0.0
            continue
        w0, w1, w2 = F[i + 1, 0, 2, b], F[i + 1, 1, 2, b], F[i + 1, 2, 2, b]  # joint axis (z of frame i')
        if prismatic[i]:
            J[0, i], J[1, i], J[2, i] = w0, w1, w2
            J[3, i], J[4, i], J[5, i] = 0.0, 0.0, 0.0
        else:
            r0, r1, r2 = p0 - F[i + 1, 0, 3, b], p1 - F[i + 1, 1, 3, b], p2 - F[i + 1, 2, 3, b]
            J[0, i] = w1 * r2 - w2 * r1
            J[1, i] = w2 * r0 - w0 * r2
            J[2, i] = w0 * r1 - w1 * r0
            J[3, i], J[4, i], J[5, i] = w0, w1, w2


@njit(cache=True, nogil=True, inline="always")
def _det_by_cholesky(J, A, L):
    """``det(J J^T)`` as the product of the Cholesky pivots ``A_jj - sum_k L_jk^2`` of ``A = J J^T``
    (``checker._cholesky``); NaN at the first pivot that is not positive."""
    nj = J.shape[1]
    for k in range(6):
        for m in range(k + 1):
            acc = 0.0
            for i in range(nj):
                acc += J[k, i] * J[m, i]
            A[k, m] = acc
            A[m, k] = acc
    det = 1.0
    for j in range(6):
        acc = 0.0
        for k in range(j):
            acc += L[j, k] * L[j, k]
        d = A[j, j] - acc
        if not d > 0.0:
            return np.nan
        det = d if j == 0 else det * d
        inv = 1.0 / np.sqrt(d)
        for i in range(j + 1, 6):
            acc = 0.0
            for k in range(j):
                acc += L[i, k] * L[j, k]
            L[i, j] = (A[i, j] - acc) * inv
    return det


@njit(cache=True, nogil=True)
def manipulability(F, first, ee_joint, ee_p, prismatic, moves_ee, out):
    """``out[b - first]`` = Yoshikawa manipulability of the ee frame at column ``b >= first`` of the stacked
    aligned joint frames ``F (nj+1, 3, 4, B)``; ``ee_p (3,)`` the ee origin in its joint's aligned frame. NaN
    where ``J J^T`` is not positive definite: no LAPACK call in here (the caller's numpy form takes those)."""
    J = np.zeros((6, prismatic.shape[0]))
    A = np.empty((6, 6))
    L = np.zeros((6, 6))
    for b in range(first, F.shape[-1]):
        _jacobian(F, b, ee_joint, ee_p, prismatic, moves_ee, J)
        det = _det_by_cholesky(J, A, L)
        out[b - first] = np.nan if np.isnan(det) else np.sqrt(max(det, 0.0))
