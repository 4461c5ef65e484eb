"""The scorer's fixed pinhole camera: base-frame points [m] -> normalised image coordinates.

MuJoCo's camera model (as ``reranker/viz.py`` draws with it, and as MuJoCo renders): a camera at ``pos``
looking at ``target`` has the forward axis ``f = (target - pos) / |.|``, the right axis
``r = f x up / |.|`` and the image-up axis ``u = r x f``. Its focal length in units of the image height is
``F = (1/2) / tan(fovy / 2)``. A point ``p`` with ``d = p - pos`` at depth ``z = d . f > 0`` lands at

    col = (aspect / 2 + F (d . r) / z) / aspect,      row = 1/2 - F (d . u) / z

as fractions of the image width and height (``aspect = W / H``; row 0 at the top, col 0 at the left;
pixel ``(i, j)`` covers ``[i, i + 1) / H x [j, j + 1) / W``). These are the coordinates of
``torch.nn.functional.grid_sample`` with ``align_corners=False`` after ``x = 2 col - 1``, ``y = 2 row - 1``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from reranker.scorer.config import CameraConfig


def camera_axes(cfg: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(pos (3,), R (3, 3))`` with the rows of ``R`` the camera's right, image-up and forward axes."""
    c = np.asarray(cfg.pos, dtype=np.float64)
    f = np.asarray(cfg.target, dtype=np.float64) - c
    f /= np.linalg.norm(f)
    r = np.cross(f, np.asarray(cfg.up, dtype=np.float64))
    r /= np.linalg.norm(r)
    return c, np.stack([r, np.cross(r, f), f])


def focal(cfg: CameraConfig) -> float:
    """``F``: the focal length in units of the image height."""
    return 0.5 / np.tan(0.5 * np.deg2rad(cfg.fovy_deg))


def project_np(cfg: CameraConfig, points: np.ndarray, aspect: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``points`` (K, 3) [m] -> ``(col, row)`` fractions (K, 2) and in front of the camera (K,) bool."""
    c, R = camera_axes(cfg)
    cam = (np.asarray(points, dtype=np.float64).reshape(-1, 3) - c) @ R.T  # (K, 3): right, up, forward
    z = cam[:, 2]
    F = focal(cfg)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([(aspect / 2 + F * cam[:, 0] / z) / aspect, 0.5 - F * cam[:, 1] / z], axis=1)
    return uv, z > 1e-6


class PinholeCamera(nn.Module):
    """``project_np`` in torch (buffers follow the module's device)."""

    pos: torch.Tensor  # buffers, registered in __init__
    R: torch.Tensor

    def __init__(self, cfg: CameraConfig) -> None:
        super().__init__()
        c, R = camera_axes(cfg)
        self.register_buffer("pos", torch.tensor(c, dtype=torch.float32), persistent=False)  # (3,) [m]
        self.register_buffer("R", torch.tensor(R, dtype=torch.float32), persistent=False)  # (3, 3)
        self.F = float(focal(cfg))

    def forward(self, points: torch.Tensor, aspect: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
        """``points`` (..., 3) [m] -> ``(col, row)`` fractions (..., 2), in front of the camera (...,) bool."""
        cam = (points - self.pos) @ self.R.T  # (..., 3)
        z = cam[..., 2]
        z_safe = torch.where(z > 1e-6, z, torch.ones_like(z))
        uv = torch.stack([(aspect / 2 + self.F * cam[..., 0] / z_safe) / aspect, 0.5 - self.F * cam[..., 1] / z_safe],
                         -1)
        return uv, z > 1e-6


def unproject_to_plane_np(cfg: CameraConfig, uv: np.ndarray, z_plane: float, aspect: float = 1.0) -> np.ndarray:
    """The base-frame points (K, 3) [m] on the plane ``z = z_plane`` that project to ``uv`` (K, 2)
    ((col, row) fractions): the inverse of ``project_np`` on that plane."""
    c, R = camera_axes(cfg)
    r, u, f = R
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    F = focal(cfg)
    d = f[None] + ((uv[:, :1] * aspect - aspect / 2) / F) * r[None] + ((0.5 - uv[:, 1:]) / F) * u[None]  # (K, 3)
    t = (z_plane - c[2]) / d[:, 2]
    return c[None] + t[:, None] * d
