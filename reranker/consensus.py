"""The consensus term of the decision (not in the paper): how close each candidate is to the other feasible ones.

A policy's samples concentrate on its mode; a plan far from every other sample is more often a failure. The
term is ``consensus_weight * log density`` (``reranker.decision.SelectConfig``) with

    density_i = mean over the other feasible candidates j of exp(-d_ij^2 / 2 sigma^2),

``d_ij`` the mean waypoint distance [m] of candidates i and j after resampling both to ``CONSENSUS_WAYPOINTS``,
plus ``GRIPPER_DISTANCE_M`` per unit of mean gripper mismatch (``consensus_distances``), and sigma the
bandwidth [m]. It needs no scorer, so the scorer's worker process (``reranker.scorer.service``) computes the
distances while the checker runs.
"""

from __future__ import annotations

import numpy as np

from reranker.trajectory import resample_position_gripper

CONSENSUS_WAYPOINTS = 32
GRIPPER_DISTANCE_M = 0.05  # [m] per unit of mean gripper-command mismatch
# The density is a mean over at most this many feasible neighbours (evenly spaced by index when there are
# more), so the term costs O(N * min(F, 64) * K) instead of O(N^2 K); below 65 feasible candidates it is exact.
CONSENSUS_MAX_NEIGHBOURS = 64
_DISTANCE_ROWS = 64  # rows of the (N, C) distance matrix computed at once: bounds the (rows, C, K, 3) temporary


def consensus_distances(cands, columns: np.ndarray | None = None) -> np.ndarray:
    """(N, C) distances [m] of the consensus term between every candidate and the candidates ``columns``
    (default: all): mean waypoint distance after resampling both to ``CONSENSUS_WAYPOINTS``, plus
    ``GRIPPER_DISTANCE_M`` per unit of mean gripper mismatch."""
    if isinstance(cands, np.ndarray) and cands.ndim == 3:  # one length: resampled at once
        P, G = resample_position_gripper(np.asarray(cands, dtype=np.float64), CONSENSUS_WAYPOINTS)
    else:
        PG = [resample_position_gripper(np.asarray(c, dtype=np.float64), CONSENSUS_WAYPOINTS) for c in cands]
        P, G = np.stack([p for p, _ in PG]), np.stack([g for _, g in PG])  # (N, K, 3), (N, K)
    cols = np.arange(len(P)) if columns is None else np.asarray(columns)
    Pt = np.ascontiguousarray(P.transpose(2, 0, 1))  # (3, N, K): each coordinate's (N, C, K) difference is contiguous
    Pc, Gc = Pt[:, cols], G[cols]  # (3, C, K), (C, K)
    d = np.empty((len(P), len(cols)))
    for r in range(0, len(P), _DISTANCE_ROWS):
        rows = slice(r, r + _DISTANCE_ROWS)
        sq = np.zeros((len(G[rows]), len(cols), CONSENSUS_WAYPOINTS))
        for c in range(3):
            diff = Pt[c, rows, None, :] - Pc[c][None]
            sq += diff * diff
        d[rows] = np.sqrt(sq).mean(-1)  # mean waypoint distance [m]
        d[rows] += GRIPPER_DISTANCE_M * np.abs(G[rows, None] - Gc[None]).mean(-1)
    return d


def consensus_neighbours(feasible: np.ndarray) -> np.ndarray:
    """Indices of the feasible candidates the density is averaged over: all of them, or
    ``CONSENSUS_MAX_NEIGHBOURS`` evenly spaced by index when there are more."""
    idx = np.flatnonzero(feasible)
    if len(idx) <= CONSENSUS_MAX_NEIGHBOURS:
        return idx
    return idx[np.unique(np.linspace(0, len(idx) - 1, CONSENSUS_MAX_NEIGHBOURS).round().astype(int))]


def consensus_log_density(cands, feasible: np.ndarray, bandwidth: float,
                          distances: np.ndarray | None = None) -> np.ndarray:
    """log of each candidate's mean Gaussian-kernel similarity to the *other* feasible candidates (N,) (at
    most ``CONSENSUS_MAX_NEIGHBOURS`` of them: ``consensus_neighbours``); 0 for all when fewer than two are
    feasible; floored at log(1e-3). ``distances``: ``consensus_distances(cands)`` if already computed (the
    scorer process computes it while the checker runs)."""
    N = len(cands)
    out = np.zeros(N)
    if np.count_nonzero(feasible) < 2:
        return out
    idx = consensus_neighbours(feasible)
    d = consensus_distances(cands, idx) if distances is None else distances[:, idx]
    k = np.exp(-0.5 * (d / bandwidth) ** 2)
    self_col = idx[None, :] == np.arange(N)[:, None]  # (N, F) a candidate is not its own neighbour
    k[self_col] = 0.0
    dens = k.sum(1) / np.maximum((~self_col).sum(1), 1)
    return np.log(np.maximum(dens, 1e-3))
