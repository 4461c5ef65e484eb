"""Candidate trajectories drawn over the egocentric image, projected with the MuJoCo camera model.

``draw_candidates`` returns the picture a person reads after a decision: the instruction above the image, every
candidate's TCP path on it (coloured by calibrated p(aligned), infeasible ones grey, dashed and crossed, the
winner thick and outlined in white; a ``feasible`` entry of None, a candidate never checked because it ranked below
the winner with ``SelectConfig(check="ranked")``, is drawn as a feasible one), and below it the colour bar of
p(aligned), a legend and the outcome.

A camera with vertical field of view ``fovy`` and image height ``H`` has the focal length
``f = (H / 2) / tan(fovy / 2)`` [px]. A point ``p_world`` maps to camera coordinates
``p_cam = R_cam^T (p_world - c_cam)`` (MuJoCo cameras look along their -z axis, y up), then to pixels
``u = W / 2 + f * x_cam / (-z_cam)``, ``v = H / 2 - f * y_cam / (-z_cam)``.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw, ImageFont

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
                    *, camera: str = "head", upscale: int = 2, instruction: str | None = None,
                    outcome: str | None = None) -> np.ndarray:
    """The image with every candidate's TCP path (module docstring); ``instruction`` in a band above it, the
    colour bar, the legend and ``outcome`` (e.g. "success", "failed: wrong_object", "abstained") in a band below.
    Returns uint8 (HEADER + H * upscale + FOOTER, W * upscale, 3); without ``instruction`` and ``outcome``, only the
    bar and the legend are added."""
    paths = _draw_paths(image, env, trajectories, scores, feasible, winner, camera=camera, upscale=upscale)
    H, W = paths.shape[:2]
    font = ImageFont.load_default(size=FONT_PX)
    header = _wrap(f"instruction: {instruction}", font, W - 2 * PAD) if instruction else []
    top = 2 * PAD + len(header) * LINE_PX if header else 0
    canvas = Image.new("RGB", (W, top + H + FOOTER_PX), BACKGROUND)
    canvas.paste(Image.fromarray(paths), (0, top))
    draw = ImageDraw.Draw(canvas)
    for k, line in enumerate(header):
        draw.text((PAD, PAD + k * LINE_PX), line, fill=TEXT, font=font)
    y = top + H + PAD
    # colour bar of p(aligned): 0 (red) -> 0.5 (yellow) -> 1 (green), with ticks
    x0, bar_w = PAD, min(W // 2 - 2 * PAD, 220)
    for dx in range(bar_w):
        draw.line([(x0 + dx, y), (x0 + dx, y + BAR_PX)], fill=_colour(dx / (bar_w - 1)))
    for v in (0.0, 0.5, 1.0):
        tx = x0 + v * (bar_w - 1)
        draw.line([(tx, y + BAR_PX), (tx, y + BAR_PX + 3)], fill=TEXT)
        draw.text((tx, y + BAR_PX + 4), f"{v:g}", fill=TEXT, font=font, anchor="mt")
    draw.text((x0, y + BAR_PX + 4 + LINE_PX), "calibrated p(aligned)", fill=TEXT, font=font)
    # legend: infeasible, winner
    lx = x0 + bar_w + 3 * PAD
    for a, b in zip(range(lx, lx + 24, 6), range(lx + 3, lx + 27, 6), strict=True):
        draw.line([(a, y + 6), (b, y + 6)], fill=INFEASIBLE, width=1)
    _cross(draw, lx + 28, y + 6)
    draw.text((lx + 38, y), "infeasible", fill=TEXT, font=font)
    wy = y + LINE_PX + 2
    draw.line([(lx, wy + 6), (lx + 24, wy + 6)], fill=WINNER_OUTLINE, width=6)
    draw.line([(lx, wy + 6), (lx + 24, wy + 6)], fill=_colour(0.8), width=3)
    draw.text((lx + 38, wy), "winner (executed)", fill=TEXT, font=font)
    if outcome:
        draw.text((lx, wy + LINE_PX + 2), f"outcome: {outcome}", fill=TEXT, font=font)
    return np.asarray(canvas)


FONT_PX, LINE_PX, PAD, BAR_PX = 13, 16, 6, 10
FOOTER_PX = 2 * PAD + BAR_PX + 4 + 3 * LINE_PX
BACKGROUND, TEXT = (24, 24, 24), (235, 235, 235)
INFEASIBLE, CROSS, WINNER_OUTLINE = (150, 150, 150), (230, 230, 230), (255, 255, 255)


def _wrap(text: str, font, width_px: int) -> list[str]:
    """``text`` broken into lines at most ``width_px`` wide."""
    lines, line = [], ""
    for word in text.split():
        trial = f"{line} {word}".strip()
        if line and font.getlength(trial) > width_px:
            lines.append(line)
            line = word
        else:
            line = trial
    lines.append(line)
    return lines


def _cross(draw: ImageDraw.ImageDraw, x: float, y: float) -> None:
    draw.line([(x - 4, y - 4), (x + 4, y + 4)], fill=CROSS, width=2)
    draw.line([(x - 4, y + 4), (x + 4, y - 4)], fill=CROSS, width=2)


def _draw_paths(image: np.ndarray, env, trajectories, scores, feasible, winner: int | None,
                *, camera: str, upscale: int) -> np.ndarray:
    """The upscaled image with every candidate's projected TCP path."""
    u = env.unwrapped
    H, W = image.shape[:2]
    img = Image.fromarray(image).resize((W * upscale, H * upscale), Image.Resampling.BILINEAR)
    draw = ImageDraw.Draw(img)
    order = [i for i in range(len(trajectories)) if i != winner] + ([winner] if winner is not None else [])
    for i in order:
        uv = project_points(u.model, u.data, camera, np.asarray(trajectories[i])[:, POS], (H, W)) * upscale
        pts = [tuple(p) for p in uv if np.isfinite(p).all()]
        if len(pts) < 2:
            continue
        if feasible[i] is not None and not feasible[i]:  # None: not checked (ranked below the winner)
            for a, b in zip(pts[:-1:2], pts[1::2], strict=False):
                draw.line([a, b], fill=INFEASIBLE, width=1)
            _cross(draw, *pts[-1])
        elif i == winner:
            draw.line(pts, fill=WINNER_OUTLINE, width=6)
            draw.line(pts, fill=_colour(scores[i]), width=3)
            x, y = pts[-1]
            draw.ellipse([x - 5, y - 5, x + 5, y + 5], outline=WINNER_OUTLINE, width=2)
        else:
            draw.line(pts, fill=_colour(scores[i]), width=1)
    return np.asarray(img)
