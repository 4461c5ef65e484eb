"""Table-plane positional encoding: image tokens and trajectory tokens located in one metric frame.

An option of the scorer (``model.spatial``; off in the paper-setting config). With a fixed, known camera
(the egocentric head camera of ``TabletopPanda-v0``), the centre of every image token's receptive field
is cast as a ray and intersected with the table plane ``z = plane_z``: the token gets the base-frame
point ``(x, y)`` it looks at. Trajectory sub-trajectory tokens get the mean of the same encoding over
their waypoints' ``(x, y)``. Both go through one fixed Fourier basis and a shared learned projection,
and are added to the tokens before the Trimodal Cross-Integration, so Eq. 8's trajectory-to-image
attention can match a grasp to the pixels under it with a bilinear form of two encodings of the same
coordinates, instead of having to learn the camera's perspective from binary labels (without it the
development scorer ignored the image: shuffling images changed its accuracy by one point).

Camera model (pinhole, as MuJoCo renders it; ``reranker/viz.py``): forward ``f = (target - pos) / |.|``,
right ``r = f x up / |.|``, image-up ``u = r x f``; focal length ``F = (H / 2) / tan(fovy / 2)`` [px];
pixel ``(col, row)`` (row down) has the ray ``f + ((col - W/2) / F) r - ((row - H/2) / F) u``.
"""

from __future__ import annotations

import numpy as np
import torch


def token_table_xy(pos, target, fovy_deg: float, rows: int, cols: int, plane_z: float = 0.0,
                   aspect: float = 1.0) -> np.ndarray:
    """``(rows cols, 2)`` base-frame ``(x, y)`` [m] where each token centre's ray meets ``z = plane_z``
    (row-major, like the CNN's flattened grid). ``aspect`` = W / H of the image. Rays that miss the plane
    (pointing up) are clamped to 10 m away along the ray's horizontal direction."""
    c, f, r, u = _camera_axes(pos, target)
    H = 1.0
    W = aspect
    F = 0.5 * H / np.tan(0.5 * np.deg2rad(fovy_deg))
    rr, cc = np.meshgrid((np.arange(rows) + 0.5) / rows * H, (np.arange(cols) + 0.5) / cols * W, indexing="ij")
    d = f[None] + ((cc.ravel() - W / 2) / F)[:, None] * r[None] - ((rr.ravel() - H / 2) / F)[:, None] * u[None]
    t = np.where(d[:, 2] < -1e-9, (plane_z - c[2]) / np.minimum(d[:, 2], -1e-9), np.inf)
    far = 10.0 / np.maximum(np.linalg.norm(d[:, :2], axis=1), 1e-9)
    t = np.minimum(t, far)
    return (c[None, :2] + t[:, None] * d[:, :2]).astype(np.float32)


def _camera_axes(pos, target):
    c = np.asarray(pos, dtype=np.float64)
    f = np.asarray(target, dtype=np.float64) - c
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    return c, f, r, np.cross(r, f)


def point_tokens(points, pos, target, fovy_deg: float, rows: int, cols: int, aspect: float = 1.0) -> np.ndarray:
    """Index (row-major, like ``token_table_xy``) of the image token each base-frame point ``(K, 3)`` [m]
    projects into, ``(K,)`` int; -1 for points behind the camera or outside the image. The inverse of
    ``token_table_xy``: the point on a token centre's ray projects into that token."""
    c, f, r, u = _camera_axes(pos, target)
    d = np.asarray(points, dtype=np.float64).reshape(-1, 3) - c
    z = d @ f
    F = 0.5 / np.tan(0.5 * np.deg2rad(fovy_deg))  # focal length in units of the image height
    with np.errstate(divide="ignore", invalid="ignore"):
        col = (aspect / 2 + F * (d @ r) / z) / aspect  # in [0, 1) inside the image
        row = 0.5 - F * (d @ u) / z
    inside = (z > 1e-9) & (col >= 0) & (col < 1) & (row >= 0) & (row < 1)
    idx = np.full(len(d), -1, dtype=np.int64)
    idx[inside] = (row[inside] * rows).astype(np.int64) * cols + (col[inside] * cols).astype(np.int64)
    return idx


def fourier_features(xy: torch.Tensor, n_freq: int, min_wavelength: float, max_wavelength: float) -> torch.Tensor:
    """``xy`` (..., 2) [m] -> (..., 4 n_freq): sin and cos of each coordinate at ``n_freq`` wavelengths
    spaced geometrically from ``max_wavelength`` to ``min_wavelength`` [m]."""
    lam = torch.logspace(np.log10(max_wavelength), np.log10(min_wavelength), n_freq, device=xy.device, dtype=xy.dtype)
    ang = 2 * np.pi * xy[..., None] / lam  # (..., 2, n_freq)
    return torch.cat([ang.sin(), ang.cos()], -1).flatten(-2)  # (..., 4 n_freq)


def segment_features(x_trj: torch.Tensor, lengths: torch.Tensor, L: int, n_freq: int, min_wavelength: float,
                     max_wavelength: float) -> torch.Tensor:
    """Mean Fourier encoding of the waypoints' ``(x, y)`` per sub-trajectory of ``L`` steps (the MTF tokens).

    ``x_trj`` (B, T_max, J) raw (un-normalised) trajectories, ``lengths`` (B,) -> (B, S, 4 n_freq) with
    ``S = ceil(T_max / L)``; padding follows ``mtf.pad_to_segments`` (the last waypoint repeated)."""
    from reranker.scorer.mtf import pad_to_segments

    x, _ = pad_to_segments(x_trj, lengths, L)  # (B, S L, J)
    B, SL, _ = x.shape
    feats = fourier_features(x[..., :2], n_freq, min_wavelength, max_wavelength)  # (B, S L, 4 n_freq)
    return feats.view(B, SL // L, L, -1).mean(2)
