"""Candidate trajectories drawn over the egocentric image, projected with the MuJoCo camera model.

A camera with vertical field of view ``fovy`` and image height ``H`` has the focal length
``f = (H / 2) / tan(fovy / 2)`` [px]. A point ``p_world`` maps to camera coordinates
``p_cam = R_cam^T (p_world - c_cam)`` (MuJoCo cameras look along their -z axis, y up), then to pixels
``u = W / 2 + f * x_cam / (-z_cam)``, ``v = H / 2 - f * y_cam / (-z_cam)``.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from reranker.trajectory import POS


def project_points(model, data, camera: str, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Pixels (K, 2) as (u, v) of world points (K, 3) [m] in ``camera``; NaN for points behind it."""
    cam = data.camera(camera)
    H, W = size
    fovy = np.deg2rad(model.camera(camera).fovy[0])
    f = 0.5 * H / np.tan(0.5 * fovy)
    R = cam.xmat.reshape(3, 3)
    p_cam = (np.asarray(points, float) - cam.xpos) @ R  # (K, 3) = R^T (p - c), row-wise
    depth = -p_cam[:, 2]
    uv = np.stack([W / 2 + f * p_cam[:, 0] / depth, H / 2 - f * p_cam[:, 1] / depth], axis=1)
    uv[depth <= 1e-6] = np.nan
    return uv


def _colour(score: float) -> tuple[int, int, int]:
    """Red (0) -> yellow (0.5) -> green (1)."""
    s = float(np.clip(score, 0.0, 1.0))
    return (int(255 * min(1.0, 2 * (1 - s))), int(255 * min(1.0, 2 * s)), 40)


def draw_candidates(image: np.ndarray, env, trajectories, scores, feasible, winner: int | None,
                    *, camera: str = "head", upscale: int = 2) -> np.ndarray:
    """The image with every candidate's TCP path: coloured by score, dashed grey with an x when
    infeasible, the winner thick and outlined in white. Returns uint8 (H * upscale, W * upscale, 3)."""
    u = env.unwrapped
    H, W = image.shape[:2]
    img = Image.fromarray(image).resize((W * upscale, H * upscale), Image.BILINEAR)
    draw = ImageDraw.Draw(img)
    order = [i for i in range(len(trajectories)) if i != winner] + ([winner] if winner is not None else [])
    for i in order:
        uv = project_points(u.model, u.data, camera, np.asarray(trajectories[i])[:, POS], (H, W)) * upscale
        pts = [tuple(p) for p in uv if np.isfinite(p).all()]
        if len(pts) < 2:
            continue
        if not feasible[i]:
            for a, b in zip(pts[:-1:2], pts[1::2], strict=False):
                draw.line([a, b], fill=(150, 150, 150), width=1)
            x, y = pts[-1]
            draw.line([(x - 4, y - 4), (x + 4, y + 4)], fill=(230, 230, 230), width=2)
            draw.line([(x - 4, y + 4), (x + 4, y - 4)], fill=(230, 230, 230), width=2)
        elif i == winner:
            draw.line(pts, fill=(255, 255, 255), width=6)
            draw.line(pts, fill=_colour(scores[i]), width=3)
            x, y = pts[-1]
            draw.ellipse([x - 5, y - 5, x + 5, y + 5], outline=(255, 255, 255), width=2)
        else:
            draw.line(pts, fill=_colour(scores[i]), width=1)
    return np.asarray(img)
