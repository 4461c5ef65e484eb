"""Glimpses: the scorer looks at the image where the trajectory acts (``model.glimpse``; not in the paper).

The paper's TCI aligns trajectory and image by cross-attention alone (Eq. 8), so the network must learn the
camera's projection from binary labels. Trained that way on our data, the scorer ignored the image (shuffling
the images changed its accuracy by 0.1 point): at the 64 x 64 input a can is 3 x 4 pixels, and which of two
same-size cans a grasp lands on was decided by guesswork. A glimpse hands the network the pixels instead:

1. **keyframes** of each candidate, read from its gripper column (``keyframe_indices``): ``grasp``, the first
   waypoint with the gripper closed (or, if it never closes, the lowest one); ``contact``, where the closed
   gripper acts (``contact_span``): where it closed before its lowest closed waypoint (a grasp), or, for a
   gripper closed in the air and lowered closed (a push), the middle of that lowest stretch, where the pushed
   object stands; ``release``, the first open waypoint
   after the grasp (else the last); ``end``, the last waypoint;
2. their TCP positions [m] are projected with the calibrated camera (``camera.py``) into the full-resolution
   input image, and a square window of ``crop_frac`` of the image height around each is resampled to
   ``patch_px`` x ``patch_px`` pixels (``crop_grid``: one bilinear ``grid_sample`` for all candidates);
3. a small CNN (stride-2 3x3 convs, GroupNorm, GELU, mean over the patch) encodes each window; with a learned
   keyframe embedding and a Fourier encoding of where it lies in the image it becomes one token of width d'
   (``GlimpseEncoder``), appended to MTF's sub-trajectory tokens: ``h_trj <- [h_trj; h_glimpse]``, so Eq. 8
   aligns both with the image and Eq. 9's text queries read the glimpses directly.

Glimpses whose point lies behind the camera or outside the image are masked out (never attended to). The
image side is prepared once per decision (``prepare``); the crops are per candidate.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from reranker.scorer.camera import PinholeCamera
from reranker.scorer.config import GlimpseConfig
from reranker.scorer.layers import sinusoidal_positions
from reranker.trajectory import GRIPPER, POS

N_LOC_FREQ = 4  # Fourier frequencies (pi, 2 pi, 4 pi, 8 pi) of a glimpse's image coordinates


def keyframe_indices(x_trj: torch.Tensor, lengths: torch.Tensor, keyframes, threshold: float = 0.5) -> torch.Tensor:
    """Waypoint index (N, K) of each named keyframe (``grasp`` / ``release`` / ``end``) of every trajectory.

    ``x_trj`` (N, T_max, J) with ``lengths`` (N,) real waypoints each; a gripper command >= ``threshold`` is
    closed. ``grasp``: the first closed waypoint, or the lowest (min z) one if the gripper never closes (also
    given for ``contact``, whose point ``GlimpseEncoder.points`` takes from ``contact_span`` instead);
    ``release``: the first open waypoint after a closed ``grasp``, else the last; ``end``: the last.
    """
    N, T, _ = x_trj.shape
    t = torch.arange(T, device=x_trj.device)[None, :]  # (1, T)
    valid = t < lengths[:, None]  # (N, T)
    closed = (x_trj[..., GRIPPER] >= threshold) & valid  # (N, T)
    first_closed = torch.where(closed, t, T).amin(1)  # (N,), T when never closed
    ever_closed = first_closed < T
    lowest = x_trj[..., 2].masked_fill(~valid, float("inf")).argmin(1)  # (N,)
    grasp = torch.where(ever_closed, first_closed, lowest)
    reopened = (t > grasp[:, None]) & valid & ~closed & ever_closed[:, None]
    last = lengths - 1
    release = torch.where(reopened, t, T).amin(1)
    release = torch.where(release < T, release, last)
    index = {"grasp": grasp, "contact": grasp, "release": release, "end": last}  # contact: GlimpseEncoder.points
    return torch.stack([index[k] for k in keyframes], 1)  # (N, K)


CONTACT_AIR = 0.03  # [m] a gripper closed this far above its lowest closed waypoint closed in the air (a push)
CONTACT_LOW = 0.01  # [m] the lowest stretch: the closed waypoints within this of the lowest


def contact_span(x_trj: torch.Tensor, lengths: torch.Tensor,
                 threshold: float = 0.5) -> tuple[torch.Tensor, torch.Tensor]:
    """First and last waypoint indices (N,), (N,) of where the closed gripper acts, from its lowest closed
    waypoint and the closed stretch around it: if the gripper closed there ``CONTACT_AIR`` or more above that
    lowest point (closed in the air, then lowered: a push), the first and last waypoints of the stretch's
    lowest part (within ``CONTACT_LOW`` of it); else where the stretch closed (a grasp), twice; a trajectory
    that never closes gives its lowest waypoint. A push closes the fingers above the object's far side and
    lowers them to push through it: the middle of the lowest part is where the object stands (the scripted
    expert's push starts ``r + 0.045`` m before the object's centre and ends ``0.10 - r`` m after it). Unlike
    ``grasp`` (the first closed waypoint) this ignores a gripper that is closed before the motion that acts."""
    N, T, _ = x_trj.shape
    t = torch.arange(T, device=x_trj.device)[None, :]  # (1, T)
    valid = t < lengths[:, None]
    closed = (x_trj[..., GRIPPER] >= threshold) & valid  # (N, T)
    opened = ~closed & valid
    z = x_trj[..., 2]
    ever = closed.any(1)
    z_closed = z.masked_fill(~closed, float("inf"))
    lowest = torch.where(ever, z_closed.argmin(1), z.masked_fill(~valid, float("inf")).argmin(1))  # (N,)
    start = torch.where(opened & (t < lowest[:, None]), t, -1).amax(1) + 1  # where the stretch closed
    stop = torch.where(opened & (t > lowest[:, None]), t, T).amin(1)  # its first open waypoint after (or T)
    z_low = z.gather(1, lowest[:, None])[:, 0]
    pushed = ever & (z.gather(1, start[:, None])[:, 0] - z_low >= CONTACT_AIR)
    low = closed & (t >= start[:, None]) & (t < stop[:, None]) & (z <= z_low[:, None] + CONTACT_LOW)
    first = torch.where(pushed, torch.where(low, t, T).amin(1), torch.where(ever, start, lowest))
    last = torch.where(pushed, torch.where(low, t, -1).amax(1), first)
    return first, last


def crop_grid(uv: torch.Tensor, crop_frac: float, patch: int, aspect: float) -> torch.Tensor:
    """``grid_sample`` coordinates (..., patch, patch, 2) of square windows centred on ``uv`` (..., 2)
    ((col, row) fractions of the image), each ``crop_frac`` of the image height on a side."""
    s = (torch.arange(patch, device=uv.device, dtype=uv.dtype) + 0.5) / patch - 0.5  # (p,) in (-1/2, 1/2)
    col = uv[..., 0, None, None] + s[None, :] * (crop_frac / aspect)  # (..., 1, p): x varies along the row
    row = uv[..., 1, None, None] + s[:, None] * crop_frac  # (..., p, 1)
    col, row = torch.broadcast_tensors(col, row)  # (..., p, p)
    return torch.stack([2 * col - 1, 2 * row - 1], -1)  # (..., p, p, 2), align_corners=False convention


def location_features(uv: torch.Tensor) -> torch.Tensor:
    """sin and cos of ``pi 2^k`` times each image coordinate, k < ``N_LOC_FREQ``: (..., 2) -> (..., 4 N_LOC_FREQ)."""
    freq = math.pi * 2.0 ** torch.arange(N_LOC_FREQ, device=uv.device, dtype=uv.dtype)  # (F,)
    ang = uv[..., None] * freq  # (..., 2, F)
    return torch.cat([ang.sin(), ang.cos()], -1).flatten(-2)


class GlimpseEncoder(nn.Module):
    """Glimpse tokens (N, K, d') of N candidates against one or N prepared images; see the module docstring."""

    def __init__(self, cfg: GlimpseConfig, d: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.camera = PinholeCamera(cfg.camera)
        H, W = cfg.source_size
        self.aspect = W / H
        layers: list[nn.Module] = []
        c_in = 3
        for c in cfg.channels:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(min(8, c), c), nn.GELU()]
            c_in = c
        self.net = nn.Sequential(*layers)
        self.proj = nn.Linear(c_in, d)
        self.loc = nn.Linear(4 * N_LOC_FREQ, d)
        self.kind = nn.Parameter(0.1 * sinusoidal_positions(len(cfg.keyframes), d))  # (K, d') keyframe embedding
        self.norm = nn.LayerNorm(d)

    def prepare(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 (B, H, W, 3) at ``source_size`` -> float (B, 3, H, W) in [-1, 1], once per decision."""
        return images.permute(0, 3, 1, 2).float() / 127.5 - 1.0

    def points(self, x_trj: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """TCP positions [m] (N, K, 3) of the keyframes of raw (un-normalised) trajectories."""
        idx = keyframe_indices(x_trj, lengths, self.cfg.keyframes, self.cfg.gripper_threshold)  # (N, K)
        points = torch.gather(x_trj[..., POS], 1, idx[..., None].expand(*idx.shape, 3))  # (N, K, 3)
        if "contact" not in self.cfg.keyframes:
            return points
        j = self.cfg.keyframes.index("contact")
        span = torch.stack(contact_span(x_trj, lengths, self.cfg.gripper_threshold), 1)  # (N, 2)
        mid = torch.gather(x_trj[..., POS], 1, span[..., None].expand(*span.shape, 3)).mean(1, keepdim=True)
        return torch.cat([points[:, :j], mid, points[:, j + 1:]], 1)  # (N, K, 3)

    def windows(self, source: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
        """The resampled windows (N, K, 3, p, p) around ``uv`` (N, K, 2) of ``source`` (1 or N, 3, H, W)."""
        N, K, _ = uv.shape
        p = self.cfg.patch_px
        grid = crop_grid(uv, self.cfg.crop_frac, p, self.aspect)  # (N, K, p, p, 2)
        if source.shape[0] == 1:  # one image for all candidates: one sampling pass over N K p rows
            out = F.grid_sample(source, grid.reshape(1, N * K * p, p, 2), align_corners=False)  # (1, 3, N K p, p)
            return out.view(3, N, K, p, p).permute(1, 2, 0, 3, 4)
        out = F.grid_sample(source, grid.reshape(N, K * p, p, 2), align_corners=False)  # (N, 3, K p, p)
        return out.view(N, 3, K, p, p).transpose(1, 2)

    def forward(self, source: torch.Tensor, x_trj: torch.Tensor, lengths: torch.Tensor):
        """``source`` (1 or N, 3, H, W) from ``prepare``, ``x_trj`` (N, T_max, J) raw, ``lengths`` (N,) ->
        tokens (N, K, d'), visible (N, K) bool, image coordinates (N, K, 2), the windows (N, K, 3, p, p)."""
        uv, in_front = self.camera(self.points(x_trj, lengths), self.aspect)  # (N, K, 2), (N, K)
        visible = in_front & (uv >= 0).all(-1) & (uv < 1).all(-1)
        uv = torch.where(visible[..., None], uv, torch.full_like(uv, 0.5))  # keep invisible ones finite
        N, K, _ = uv.shape
        w = self.windows(source, uv)  # (N, K, 3, p, p)
        f = self.net(w.reshape(N * K, *w.shape[2:])).mean((2, 3))  # (N K, C)
        h = self.proj(f).view(N, K, -1) + self.loc(location_features(uv)) + self.kind  # (N, K, d')
        return self.norm(h), visible, uv, w
