"""The capsule lower bounds of ``reranker.feasibility.collision``, compiled with numba.

The numpy form (``_segment_distance`` and ``_scene_bounds`` on batch-last arrays) costs some fifty numpy calls
per batch, whatever its size: about 0.5 ms per call of the swept test's bisection, whose batches hold a few
hundred (pair, configuration) entries, and a third of the waypoint stage's bound time on 4,097 columns. Here
each entry is a few dozen flops in one loop. The formulas are the numpy ones written out (the same Ericson
closest points, the same face planes); every value is a lower bound on coal's distance, so the checker's
verdicts do not depend on which form computed it (a bound only decides where coal runs and which stretches the
motion bound certifies).

A capsule table is ``joint (C,)`` int64, end ``a (C, 3)`` and axis ``d (C, 3)`` in its aligned joint frame,
radius ``r (C,)`` and squared length ``len2 (C,)``; ``F (nj+1, 3, 4, B)`` holds the stacked joint frames
(``BatchKinematics.transforms``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_EPS = 1e-12  # reranker.feasibility.collision._EPS


@njit(cache=True, nogil=True, inline="always")
def _place(F, b, c, joint, a, d, out):
    """Capsule ``c`` at column ``b`` in the base frame: ``out[:3]`` its end, ``out[3:]`` its axis."""
    j = joint[c]
    for k in range(3):
        R0, R1, R2 = F[j, k, 0, b], F[j, k, 1, b], F[j, k, 2, b]
        out[k] = R0 * a[c, 0] + R1 * a[c, 1] + R2 * a[c, 2] + F[j, k, 3, b]
        out[3 + k] = R0 * d[c, 0] + R1 * d[c, 1] + R2 * d[c, 2]


@njit(cache=True, nogil=True, inline="always")
def _segments(X, Y, aa, ee):
    """Distance between the segments ``[X[:3], X[:3] + X[3:]]`` and ``[Y[:3], Y[:3] + Y[3:]]`` with squared
    lengths ``aa``, ``ee`` (``collision._segment_distance``, Ericson's closest points)."""
    r0, r1, r2 = X[0] - Y[0], X[1] - Y[1], X[2] - Y[2]
    bb = X[3] * Y[3] + X[4] * Y[4] + X[5] * Y[5]
    c = X[3] * r0 + X[4] * r1 + X[5] * r2
    f = Y[3] * r0 + Y[4] * r1 + Y[5] * r2
    denom = aa * ee - bb * bb
    inv_a, inv_e = 1.0 / max(aa, _EPS), 1.0 / max(ee, _EPS)
    s = 0.0
    if denom > _EPS:
        s = min(max((bb * f - c * ee) / denom, 0.0), 1.0)
    t = (bb * s + f) * inv_e
    if t < 0.0:
        s = min(max(-c * inv_a, 0.0), 1.0)
        t = 0.0
    elif t > 1.0:
        s = min(max((bb - c) * inv_a, 0.0), 1.0)
        t = 1.0
    g0 = r0 + s * X[3] - t * Y[3]
    g1 = r1 + s * X[4] - t * Y[4]
    g2 = r2 + s * X[5] - t * Y[5]
    return np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)


@njit(cache=True, nogil=True, inline="always")
def _box(X, o, box_n, box_c):
    """``max_faces min(sd_f(a), sd_f(a + d))`` of the placed capsule axis ``X`` against box ``o``."""
    best = -np.inf
    for f in range(box_n.shape[1]):
        n0, n1, n2 = box_n[o, f, 0], box_n[o, f, 1], box_n[o, f, 2]
        sd_a = n0 * X[0] + n1 * X[1] + n2 * X[2] - box_c[o, f]
        sd_b = n0 * X[3] + n1 * X[4] + n2 * X[5] + sd_a
        best = max(best, min(sd_a, sd_b))
    return best


@njit(cache=True, nogil=True)
def self_grid(F, ci, cj, joint, a, d, r, len2, out):
    """``out[k, b]`` = distance of capsules ``ci[k]``, ``cj[k]`` at every column ``b``."""
    P = np.empty((joint.shape[0], 6))
    used = np.zeros(joint.shape[0], dtype=np.bool_)
    for k in range(ci.shape[0]):
        used[ci[k]] = True
        used[cj[k]] = True
    caps = np.flatnonzero(used)
    for b in range(out.shape[1]):
        for c in caps:  # each capsule placed once per column
            _place(F, b, c, joint, a, d, P[c])
        for k in range(ci.shape[0]):
            i, j = ci[k], cj[k]
            out[k, b] = _segments(P[i], P[j], len2[i], len2[j]) - r[i] - r[j]


@njit(cache=True, nogil=True)
def scene_grid(F, cg, co, joint, a, d, r, box_n, box_c, out):
    """``out[k, b]`` = box bound of capsule ``cg[k]`` against box ``co[k]`` at every column ``b``."""
    X = np.empty(6)
    for b in range(out.shape[1]):
        for k in range(cg.shape[0]):
            _place(F, b, cg[k], joint, a, d, X)
            out[k, b] = _box(X, co[k], box_n, box_c) - r[cg[k]]


@njit(cache=True, nogil=True)
def self_entries(F, cols, ci, cj, fi, fj, horizon, joint, a, d, r, len2, out):
    """Per entry e: the distance of capsules ``ci[e], cj[e]`` at column ``cols[e]``, raised to that of the
    finer capsules ``fi[e], fj[e]`` where it is below ``horizon`` (either is a lower bound: the larger one)."""
    X, Y = np.empty(6), np.empty(6)
    for e in range(cols.shape[0]):
        b, i, j = cols[e], ci[e], cj[e]
        _place(F, b, i, joint, a, d, X)
        _place(F, b, j, joint, a, d, Y)
        lb = _segments(X, Y, len2[i], len2[j]) - r[i] - r[j]
        if lb < horizon:
            i, j = fi[e], fj[e]
            _place(F, b, i, joint, a, d, X)
            _place(F, b, j, joint, a, d, Y)
            lb = max(lb, _segments(X, Y, len2[i], len2[j]) - r[i] - r[j])
        out[e] = lb


@njit(cache=True, nogil=True)
def scene_entries(F, cols, cg, fg, o, horizon, joint, a, d, r, box_n, box_c, out):
    """Per entry e: the box bound of capsule ``cg[e]`` against box ``o[e]`` at column ``cols[e]``, raised to that
    of the finer capsule ``fg[e]`` where it is below ``horizon``."""
    X = np.empty(6)
    for e in range(cols.shape[0]):
        b, g = cols[e], cg[e]
        _place(F, b, g, joint, a, d, X)
        lb = _box(X, o[e], box_n, box_c) - r[g]
        if lb < horizon:
            g = fg[e]
            _place(F, b, g, joint, a, d, X)
            lb = max(lb, _box(X, o[e], box_n, box_c) - r[g])
        out[e] = lb


@njit(cache=True, nogil=True, inline="always")
def _shape_in_box(F, b, j, g, o, R_al, p_al, Ro, po, M3, A1, A, v, t):
    """Rotation ``A (3, 3)`` and origin ``t (3,)`` of geometry g's shape frame (on joint j) at column ``b`` in the
    frame of box ``o``: ``Ro^T M R_al``, ``(M p_al + m - po) Ro`` (``exact_scene_batch``'s order)."""
    for i in range(3):
        for k in range(3):
            M3[i, k] = F[j, i, k, b]
    for i in range(3):
        for k in range(3):
            A1[i, k] = Ro[o, 0, i] * M3[0, k] + Ro[o, 1, i] * M3[1, k] + Ro[o, 2, i] * M3[2, k]
    for i in range(3):
        for k in range(3):
            A[i, k] = A1[i, 0] * R_al[g, 0, k] + A1[i, 1] * R_al[g, 1, k] + A1[i, 2] * R_al[g, 2, k]
        v[i] = M3[i, 0] * p_al[g, 0] + M3[i, 1] * p_al[g, 1] + M3[i, 2] * p_al[g, 2] + F[j, i, 3, b] - po[o, i]
    for k in range(3):
        t[k] = v[0] * Ro[o, 0, k] + v[1] * Ro[o, 1, k] + v[2] * Ro[o, 2, k]


@njit(cache=True, nogil=True, inline="always")
def _extremes(P, n, i_min, i_max):
    """Per axis, the first vertex of ``P[:n]`` with the smallest and with the largest coordinate."""
    for i in range(3):
        i_min[i], i_max[i] = 0, 0
        for q in range(1, n):
            if P[q, i] < P[i_min[i], i]:
                i_min[i] = q
            if P[q, i] > P[i_max[i], i]:
                i_max[i] = q


@njit(cache=True, nogil=True)
def box_faces(F, cols, geoms, obstacles, joint, R_al, p_al, verts, vstart, Ro, po, lo, hi, out_d, out_ok):
    """``CollisionModel.exact_scene_batch``'s face test per entry e (geometry ``geoms[e]``, a convex polytope
    with vertices ``verts[vstart[g]:vstart[g + 1]]`` in its shape frame, against box obstacle ``obstacles[e]``
    at column ``cols[e]``): ``out_d[e] = max_f min_v sd_f(v)``, a lower bound on the distance, and ``out_ok[e]``
    where it is the distance itself (positive, and the vertex attaining it projects inside that face)."""
    P = np.empty((verts.shape[0], 3))
    M3, A1, A = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    v, t = np.empty(3), np.empty(3)
    i_min, i_max = np.empty(3, dtype=np.int64), np.empty(3, dtype=np.int64)
    for e in range(cols.shape[0]):
        g, o = geoms[e], obstacles[e]
        _shape_in_box(F, cols[e], joint[g], g, o, R_al, p_al, Ro, po, M3, A1, A, v, t)
        n = vstart[g + 1] - vstart[g]
        for q in range(n):  # the vertices in the box frame
            x = verts[vstart[g] + q]
            for i in range(3):
                P[q, i] = x[0] * A[i, 0] + x[1] * A[i, 1] + x[2] * A[i, 2] + t[i]
        _extremes(P, n, i_min, i_max)
        best, face = -np.inf, 0
        for f in range(6):  # faces +x +y +z -x -y -z
            d = P[i_min[f], f] - hi[o, f] if f < 3 else lo[o, f - 3] - P[i_max[f - 3], f - 3]
            if d > best:
                best, face = d, f
        out_d[e] = best
        q = i_min[face] if face < 3 else i_max[face - 3]
        ok = best > 0.0
        for i in range(3):  # only the face's own plane coordinate may lie outside the box
            if i != face % 3 and not (lo[o, i] - 1e-12 <= P[q, i] <= hi[o, i] + 1e-12):
                ok = False
        out_ok[e] = ok
