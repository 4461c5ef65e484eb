"""Attribute heads (``model.attributes``; not in the paper): name what a glimpse shows and what the instruction
asks for, and add how well the two agree to the classifier's logits.

Glimpses let the scorer look where the gripper closes, but the object names of the instruction are learned
as wholes: a model trained without the held-out "blue block" and "7up can" met them as strangers (top-1 59% on
the grounding benchmark's held-out objects, against 92% on seen ones). Attributes compose where names do not,
so the grounding is factored through them:

- ``glimpse_heads``: per glimpse token ``h_g`` (N, K, d'), logits over the colours and the categories of
  ``AttributeConfig`` plus "none" (no object under the window);
- ``text_heads``: from the instruction's tokens (their masked mean), logits over the colours and categories
  of its target;
- ``agreement``: for the ``keyframe`` glimpse (the grasp), ``a_attr = log sum_c p_glimpse(c) p_text(c)`` for
  colour and category (the probability that the two name the same value; "none" agrees with nothing), zero
  for a glimpse outside the image;
- ``gate``: a 2 x 2 linear map of ``(a_colour, a_category)`` added to Eq. 10's logits (zero at initialisation,
  so the option starts as the plain model).

In training the heads get their own cross-entropies (``attribute_targets``): the object whose centre projects
nearest to each glimpse's centre, within half a window, names its colour and category, and the instruction's
target (``metadata['target']``) the text heads'; samples record the objects (``objects_xyz``, ``objects_attr``).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from reranker.scorer.camera import project_np
from reranker.scorer.config import AttributeConfig, GlimpseConfig
from reranker.scorer.layers import masked_mean

IGNORE = -100  # cross-entropy's ignore_index: a target this sample does not have
AGREEMENT_FLOOR = 1e-4


class AttributeHeads(nn.Module):
    def __init__(self, cfg: AttributeConfig, keyframes: tuple[str, ...], d: int) -> None:
        super().__init__()
        C, K = len(cfg.colours), len(cfg.categories)
        self.k = keyframes.index(cfg.keyframe)
        self.glimpse_colour, self.glimpse_category = nn.Linear(d, C + 1), nn.Linear(d, K + 1)  # + "none"
        self.text_colour, self.text_category = nn.Linear(d, C), nn.Linear(d, K)
        self.gate = nn.Linear(2, 2)  # zeroed by reset_gate after the model's weight init

    def reset_gate(self) -> None:
        nn.init.zeros_(self.gate.weight)
        nn.init.zeros_(self.gate.bias)

    def text_heads(self, h_txt: torch.Tensor, txt_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, S, d'), (B, S) -> the target's colour (B, C) and category (B, K) logits."""
        h = masked_mean(h_txt, txt_mask)  # (B, d')
        return self.text_colour(h), self.text_category(h)

    def glimpse_heads(self, h_g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, K, d') glimpse tokens -> colour (N, K, C + 1) and category (N, K, Kc + 1) logits."""
        return self.glimpse_colour(h_g), self.glimpse_category(h_g)

    def agreement(self, g_colour, g_category, t_colour, t_category, visible: torch.Tensor) -> torch.Tensor:
        """``(a_colour, a_category)`` (N, 2) of the keyframe glimpse against the text (batch 1 or N)."""
        out = []
        for g, t in ((g_colour, t_colour), (g_category, t_category)):
            p_g = torch.softmax(g[:, self.k], -1)[:, :-1]  # (N, C): "none" agrees with no value
            p_t = torch.softmax(t, -1)  # (1 or N, C)
            out.append(torch.log((p_g * p_t).sum(-1).clamp(min=AGREEMENT_FLOOR)))  # (N,)
        return torch.stack(out, -1) * visible[:, self.k, None].to(g_colour.dtype)  # (N, 2)


def parse_objects_attr(metadata: dict) -> list[tuple[str, str, str, np.ndarray]]:
    """(name, colour, category, centre [m]) of every object a sample records (``objects_attr``: "name=colour,
    category;...", ``objects_xyz``: "name=x,y,z;..."); [] when it records none."""
    xyz = {k: np.array([float(v) for v in p.split(",")]) for k, p in
           (item.split("=") for item in metadata.get("objects_xyz", "").split(";") if item)}
    out = []
    for item in metadata.get("objects_attr", "").split(";"):
        if item:
            name, attrs = item.split("=")
            colour, category = attrs.split(",")
            if name in xyz:
                out.append((name, colour, category, xyz[name]))
    return out


def attribute_targets(metadata: list[dict], uv: torch.Tensor, cfg: AttributeConfig, glimpse: GlimpseConfig):
    """Targets of the four heads: glimpse colour and category (B, K) (``len(names)`` = none, ``IGNORE`` where a
    sample records no objects or an attribute outside the vocabulary) from the object whose centre projects
    nearest to each glimpse centre ``uv`` (B, K, 2) within half a window; the text heads' (B,) from the
    instruction's target."""
    B, K, _ = uv.shape
    colours = {c: i for i, c in enumerate(cfg.colours)}
    categories = {c: i for i, c in enumerate(cfg.categories)}
    g_col = torch.full((B, K), IGNORE, dtype=torch.long)
    g_cat = torch.full((B, K), IGNORE, dtype=torch.long)
    t_col = torch.full((B,), IGNORE, dtype=torch.long)
    t_cat = torch.full((B,), IGNORE, dtype=torch.long)
    H, W = glimpse.source_size
    aspect = W / H
    uv_np = uv.detach().cpu().numpy()
    for b, m in enumerate(metadata):
        objs = parse_objects_attr(m)
        if not objs:
            continue
        for name, colour, category, _ in objs:
            if name == m.get("target"):
                t_col[b], t_cat[b] = colours.get(colour, IGNORE), categories.get(category, IGNORE)
        centres, front = project_np(glimpse.camera, np.stack([o[3] for o in objs]), aspect)  # (n, 2)
        d = np.hypot((uv_np[b, :, None, 0] - centres[None, :, 0]) * aspect, uv_np[b, :, None, 1] - centres[None, :, 1])
        d[:, ~front] = np.inf  # (K, n) distances in units of the image height
        for k in range(K):
            j = int(np.argmin(d[k]))
            if d[k, j] <= glimpse.crop_frac / 2:
                g_col[b, k] = colours.get(objs[j][1], IGNORE)
                g_cat[b, k] = categories.get(objs[j][2], IGNORE)
            else:
                g_col[b, k], g_cat[b, k] = len(colours), len(categories)
    return g_col, g_cat, t_col, t_cat


def attribute_loss(aux: dict, targets) -> torch.Tensor:
    """Sum of the four heads' cross-entropies (each 0 when it has no target in the batch)."""
    g_col, g_cat, t_col, t_cat = (t.to(aux["glimpse_colour"].device) for t in targets)
    loss = aux["glimpse_colour"].new_zeros(())
    for logits, target in ((aux["glimpse_colour"], g_col), (aux["glimpse_category"], g_cat),
                           (aux["text_colour"], t_col), (aux["text_category"], t_cat)):
        if (target != IGNORE).any():
            loss = loss + F.cross_entropy(logits.reshape(-1, logits.shape[-1]), target.reshape(-1), ignore_index=IGNORE)
    return loss
