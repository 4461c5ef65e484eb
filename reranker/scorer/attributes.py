"""Attribute heads (``model.attributes``; not in the paper): name what a glimpse shows and what the instruction
asks for, and add how well the two agree to the classifier's logits.

Glimpses let the scorer look where the gripper closes, but the object names of the instruction are learned
as wholes: a model trained without the held-out "blue block" and "7up can" met them as strangers (top-1 59% on
the grounding benchmark's held-out objects, against 92% on seen ones). Attributes compose where names do not,
so the grounding is factored through them:

- ``glimpse_heads``: per glimpse, logits over the colours (from its token ``h_g``) and the categories (from
  a small CNN on its window's luminance: every training object has its own colour, and a category learned
  from colour would call a green can a block) of ``AttributeConfig``, each plus "none" (no object there);
- ``text_heads``: two learned queries attend over the instruction's tokens, one for its target and one for
  its reference, and shared classifiers name each one's colour and category (so "blue", read as a
  reference in "the blue plate", means blue in "the blue block" too). With ``text_colour: words`` the colour
  is not a classifier but the attended tokens' cosine similarity to each colour word's own features (its
  *prototype*: the frozen text encoder's tokens of the word in "the <colour> object"), scaled: a learned
  classifier on contextual tokens learned "red block" and "green block" as wholes and named the held-out
  "blue block" green, while the token "blue" is near the prototype of blue (cosine 0.9, against <= 0.4 for
  the other colours, MiniLM) in any name;
- with ``text_category: words`` the category too is a similarity, to each category's nouns (``category_words``,
  the best noun of each): a learned classifier called the held-out "green 7up can" a block in 36 of 120
  instructions, "green" having been seen on a block and a lime only;
- with ``glimpse_colour: pixels`` the glimpse's colour is read by ``PixelColour``, a per-pixel MLP pooled
  towards the window's centre: a CNN learns colours with shapes, and named the held-out blue block's grasp
  windows blue in 65% of cases (a pixel head trained alone 87%; inside the scorer's training it fails on yellow and
  orange: ``benchmarks/results/grounding_options.md``);
- ``agreement``: for the ``keyframe`` glimpse (the grasp), ``a_attr = log sum_c p_glimpse(c) p_text(c)`` for
  colour and category (the probability that the two name the same value; "none" agrees with nothing), zero
  for a glimpse outside the image;
- ``gate``: a 2 x 2 linear map of ``(a_colour, a_category)`` added to Eq. 10's logits (zero at initialisation,
  so the option starts as the plain model).

With ``intent`` (``IntentHeads``) the same factoring names what the arm is asked to do: the instruction's intent
(its task family, a push's direction) from its tokens, the trajectory's from its own MTF tokens, and their agreement
through a gate of its own.

In training the heads get their own cross-entropies (``attribute_targets``): the object under each glimpse's
centre names its colour and category (``glimpse_targets``: the nearest object's centre within half a window, or
the object whose footprint holds the centre, with the windows that show only a part of an object ignored), and
the instruction's target (``metadata['target']``) the text heads'; samples record the objects (``objects_xyz``,
``objects_attr``, ``objects_radius``).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from reranker.errors import InvalidInputError
from reranker.scorer.camera import camera_axes, focal, project_np
from reranker.scorer.config import AttributeConfig, GlimpseConfig

IGNORE = -100  # cross-entropy's ignore_index: a target this sample does not have
AGREEMENT_FLOOR = 1e-4


SHAPE_CHANNELS = (16, 32, 64)  # the category head's own CNN on the windows' luminance


def _small_cnn(c_in: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for c in SHAPE_CHANNELS:
        layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(min(8, c), c), nn.GELU()]
        c_in = c
    return nn.Sequential(*layers)


PROTOTYPE_TEMPLATE = "the {} object"  # a colour word's context for its prototype (one token before it + CLS)
PROTOTYPE_SCALE = 10.0  # initial scale of the colour words' cosine similarities (logits)


def word_prototypes(encode, words: tuple[str, ...]) -> torch.Tensor:
    """(len(words), D) unit vectors: each word's token features (mean over its tokens) in
    ``PROTOTYPE_TEMPLATE``, from the text encoder's ``encode`` (texts -> per-text (S_i, D) token features). The
    word's tokens are the ones the template gains over the template without it, after the leading token and
    "the" (a [CLS]-first encoder, as MiniLM and the tests' hash encoder are)."""
    empty = PROTOTYPE_TEMPLATE.replace("{} ", "")
    feats = encode([PROTOTYPE_TEMPLATE.format(w) for w in words] + [empty])
    base = feats[-1].shape[0]
    out = []
    for w, f in zip(words, feats[:-1], strict=True):
        n = f.shape[0] - base
        if n < 1:
            raise InvalidInputError(f"the text encoder gives the word {w!r} no token of its own in "
                                    f"{PROTOTYPE_TEMPLATE.format(w)!r}")
        out.append(f[2:2 + n].float().mean(0))
    return F.normalize(torch.stack(out), dim=-1)


PIXEL_CHANNELS = 32  # the per-pixel colour MLP's width (glimpse_colour "pixels")
CENTRE_SIGMA = 0.25  # of the window's side: the Gaussian weight that pools the pixels towards the centre


class PixelColour(nn.Module):
    """``glimpse_colour: pixels``: a per-pixel MLP (1 x 1 convolutions) over the window's true colours, pooled
    by a Gaussian weight around its centre, both as a weighted mean and a weighted max (the share of a colour
    and whether it is there at all), then a linear map to the colours and "none". No pixel sees its
    neighbours, so no shape can be learned with a colour."""

    weight: torch.Tensor  # buffer (1, 1, p, p)

    def __init__(self, n_out: int, patch: int) -> None:
        super().__init__()
        c = PIXEL_CHANNELS
        self.mlp = nn.Sequential(nn.Conv2d(3, c, 1), nn.GELU(), nn.Conv2d(c, c, 1), nn.GELU())
        s = (torch.arange(patch, dtype=torch.float32) + 0.5) / patch - 0.5  # (p,)
        w = torch.exp(-(s[:, None] ** 2 + s[None, :] ** 2) / (2 * CENTRE_SIGMA ** 2))
        self.register_buffer("weight", (w / w.max())[None, None], persistent=False)
        self.out = nn.Linear(2 * PIXEL_CHANNELS, n_out)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        """(M, 3, p, p) in [-1, 1] -> logits (M, n_out)."""
        f = self.mlp(windows) * self.weight  # (M, c, p, p); GELU >= -0.17, so the weight pulls edges to ~0
        mean = f.sum((2, 3)) / self.weight.sum()
        return self.out(torch.cat([mean, f.amax((2, 3))], -1))


def query_pool(queries: torch.Tensor, h: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Learned queries (Q, d') attending over tokens (B, S, d') with mask (B, S) (True where valid): the attention
    (B, Q, S) and the pooled tokens (B, Q, d'), scaled dot products as in attention."""
    scores = torch.einsum("qd,bsd->bqs", queries, h) / h.shape[-1] ** 0.5  # (B, Q, S)
    attn = torch.softmax(scores.masked_fill(~mask[:, None, :], float("-inf")), -1)
    return attn, attn @ h


def intent_name(metadata: dict) -> str | None:
    """The intent a sample's instruction names (``AttributeConfig.intents``): its ``task_family``, and for a push
    ``push_<direction>``; None when the metadata does not say."""
    family = metadata.get("task_family")
    if not family:
        return None
    if family == "push":
        direction = metadata.get("direction")
        return f"push_{direction}" if direction not in (None, "", "None") else None
    return str(family)


class IntentHeads(nn.Module):
    """``attributes.intent``: the instruction's intent from two learned queries over its tokens, the trajectory's
    from its MTF tokens (masked mean and max, then a two-layer MLP), both logits over ``intents``; their
    agreement ``log sum_v p_traj(v) p_text(v)`` (N, 1) enters the logits through ``gate`` (1 -> 2, zero at
    initialisation). The trajectory head sees no image and no instruction: a push to the left is one whatever
    it was asked."""

    def __init__(self, n: int, d: int) -> None:
        super().__init__()
        self.queries = nn.Parameter(torch.zeros(2, d))  # set by reset
        self.text = nn.Linear(2 * d, n)
        self.trajectory = nn.Sequential(nn.Linear(2 * d, d), nn.GELU(), nn.Linear(d, n))
        self.gate = nn.Linear(1, 2)  # zeroed by reset

    def reset(self, generator: torch.Generator) -> None:
        nn.init.zeros_(self.gate.weight)
        nn.init.zeros_(self.gate.bias)
        with torch.no_grad():
            self.queries.copy_(0.02 * torch.randn(self.queries.shape, generator=generator))

    def text_logits(self, h_txt: torch.Tensor, txt_mask: torch.Tensor) -> torch.Tensor:
        """(B, S, d'), (B, S) -> (B, n)."""
        return self.text(query_pool(self.queries, h_txt, txt_mask)[1].flatten(1))  # (B, n)

    def trajectory_logits(self, h_trj: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """MTF's sub-trajectory tokens (N, S, d') and their mask (N, S), True where valid -> (N, n)."""
        w = mask.to(h_trj.dtype)[..., None]  # (N, S, 1)
        mean = (h_trj * w).sum(1) / w.sum(1).clamp(min=1.0)
        top = h_trj.masked_fill(~mask[..., None], float("-inf")).amax(1)
        return self.trajectory(torch.cat([mean, top], -1))  # (N, n)

    @staticmethod
    def agreement(traj: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        """(N, n) and (1 or N, n) logits -> (N, 1): the log probability that the two name the same intent."""
        p = (torch.softmax(traj, -1) * torch.softmax(text, -1)).sum(-1, keepdim=True)
        return torch.log(p.clamp(min=AGREEMENT_FLOOR))


class AttributeHeads(nn.Module):
    colour_prototypes: torch.Tensor  # buffer (text_colour "words"), registered in __init__
    category_prototypes: torch.Tensor  # buffer (text_category "words"): one row per noun of category_words
    text_colour: nn.Linear  # text_colour "learned" only
    text_category: nn.Linear  # text_category "learned" only
    colour_pixels: PixelColour  # glimpse_colour "pixels" only

    def __init__(self, cfg: AttributeConfig, keyframes: tuple[str, ...], d: int, d_text: int,
                 patch: int = 24) -> None:
        super().__init__()
        C, K = len(cfg.colours), len(cfg.categories)
        self._colours = tuple(cfg.colours)
        self.colour_words = cfg.text_colour == "words"
        if self.colour_words:  # set by set_colour_prototypes (saved with the weights)
            self.register_buffer("colour_prototypes", torch.zeros(C, d_text))
            self.colour_scale = nn.Parameter(torch.tensor(PROTOTYPE_SCALE))
            self.colour_bias = nn.Parameter(torch.zeros(C))
        self.category_words = cfg.text_category == "words"
        if self.category_words:  # set by set_category_prototypes; nouns in the order of cfg.categories
            nouns = [(k, w) for k in cfg.categories for w in cfg.category_words[k]]
            self.nouns = tuple(w for _, w in nouns)
            self.noun_groups = tuple(tuple(i for i, (k2, _) in enumerate(nouns) if k2 == k) for k in cfg.categories)
            self.register_buffer("category_prototypes", torch.zeros(len(nouns), d_text))
            self.category_scale = nn.Parameter(torch.tensor(PROTOTYPE_SCALE))
            self.category_bias = nn.Parameter(torch.zeros(K))
        self.k = keyframes.index(cfg.keyframe)
        self.colour_from_windows = cfg.colour_invariant or cfg.glimpse_colour == "pixels"
        self.colour_per_pixel = cfg.glimpse_colour == "pixels"
        if self.colour_per_pixel:  # the windows' true colours, pixel by pixel
            self.colour_pixels = PixelColour(C + 1, patch)
        elif self.colour_from_windows:  # the windows' true colours, through a CNN of its own
            self.colour_net = _small_cnn(3)
            self.glimpse_colour = nn.Linear(SHAPE_CHANNELS[-1], C + 1)  # + "none"
        else:  # from the glimpse token
            self.glimpse_colour = nn.Linear(d, C + 1)
        self.shape = _small_cnn(1)
        self.glimpse_category = nn.Linear(SHAPE_CHANNELS[-1], K + 1)
        self.queries = nn.Parameter(torch.zeros(2, d))  # the target's and the reference's (set by reset)
        if not self.colour_words:
            self.text_colour = nn.Linear(d, C)
        if not self.category_words:
            self.text_category = nn.Linear(d, K)
        self.gate = nn.Linear(2, 2)  # zeroed by reset after the model's weight init
        self.intent = IntentHeads(len(cfg.intents), d) if cfg.intent else None

    def reset(self, generator: torch.Generator) -> None:
        """After the model's weight init: the gate at zero (the option starts as the plain model), the two
        text queries small and distinct."""
        nn.init.zeros_(self.gate.weight)
        nn.init.zeros_(self.gate.bias)
        with torch.no_grad():
            self.queries.copy_(0.02 * torch.randn(self.queries.shape, generator=generator))
        if self.intent is not None:
            self.intent.reset(generator)

    def _copy_prototypes(self, kind: str, enabled: bool, option: str, prototypes: torch.Tensor) -> None:
        buffer = getattr(self, f"{kind}_prototypes", None)
        if not enabled or buffer is None:
            raise InvalidInputError(f"set_{kind}_prototypes: this model's attributes.{option} is 'learned'")
        if tuple(prototypes.shape) != tuple(buffer.shape):
            raise InvalidInputError(f"{kind} prototypes must be {tuple(buffer.shape)}; got {tuple(prototypes.shape)}")
        with torch.no_grad():
            buffer.copy_(F.normalize(prototypes.float(), dim=-1))

    def set_colour_prototypes(self, prototypes: torch.Tensor) -> None:
        """The colour words' prototypes (C, D_txt) (``word_prototypes``), before training."""
        self._copy_prototypes("colour", self.colour_words, "text_colour", prototypes)

    def set_category_prototypes(self, prototypes: torch.Tensor) -> None:
        """The category nouns' prototypes (n_nouns, D_txt) (``word_prototypes`` of ``self.nouns``, in that order),
        before training."""
        self._copy_prototypes("category", self.category_words, "text_category", prototypes)

    def set_prototypes(self, encode) -> None:
        """Both kinds of word prototypes this model uses, from the text encoder's ``encode``."""
        if self.colour_words:
            self.set_colour_prototypes(word_prototypes(encode, self._colours))
        if self.category_words:
            self.set_category_prototypes(word_prototypes(encode, self.nouns))

    def _similarities(self, kind: str, option: str, unit: torch.Tensor | None) -> torch.Tensor:
        """Cosine similarities (B, S, n) of the unit-normalised tokens to the ``kind`` prototypes."""
        buffer = getattr(self, f"{kind}_prototypes")
        assert unit is not None  # text_heads checks that the tokens were given
        if not bool(buffer.any()):
            raise InvalidInputError(f"attributes.{option} 'words': the {kind} prototypes were never set "
                                    "(set_prototypes(text_encoder.encode) before training)")
        return unit @ buffer.T

    def text_heads(self, h_txt: torch.Tensor, txt_mask: torch.Tensor, txt_tokens: torch.Tensor | None = None):
        """(B, S, d'), (B, S) [, the encoder's tokens (B, S, D_txt)] -> ((colour (B, C), category (B, K)) of the
        target, the same of the reference): each a learned query's attention over the instruction's tokens,
        then the shared classifiers, so a word read in one role ("the blue plate") names the same value in the
        other ("the blue block"); with ``text_colour: words`` the colour from the attended tokens' similarity
        to the colour words (``txt_tokens`` needed)."""
        attn, pooled = query_pool(self.queries, h_txt, txt_mask)  # (B, 2, S), (B, 2, d')
        if (self.colour_words or self.category_words) and txt_tokens is None:
            raise InvalidInputError("attributes.text_colour / text_category 'words' need the text encoder's tokens")
        unit = F.normalize(txt_tokens, dim=-1) if txt_tokens is not None else None
        if self.category_words:
            nouns = self._similarities("category", "text_category", unit)  # (B, S, n_nouns)
            sims = torch.stack([nouns[..., list(g)].amax(-1) for g in self.noun_groups], -1)  # (B, S, K)
            cat = self.category_scale * (attn @ sims) + self.category_bias  # (B, 2, K)
        else:
            cat = self.text_category(pooled)  # (B, 2, K)
        if self.colour_words:
            sims = self._similarities("colour", "text_colour", unit)  # (B, S, C)
            col = self.colour_scale * (attn @ sims) + self.colour_bias  # (B, 2, C)
        else:
            col = self.text_colour(pooled)  # (B, 2, C)
        return (col[:, 0], cat[:, 0]), (col[:, 1], cat[:, 1])

    def glimpse_heads(self, h_g: torch.Tensor, windows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Glimpse tokens (N, K, d') and their windows (N, K, 3, p, p) -> colour (N, K, C + 1) and category
        (N, K, Kc + 1) logits; the category from the windows' luminance alone, so that a shape is not learned
        as a colour (every training object has its own colour)."""
        N, K = h_g.shape[:2]
        lum = windows.mean(2, keepdim=True).reshape(N * K, 1, *windows.shape[-2:])  # (N K, 1, p, p)
        shape = self.shape(lum).mean((2, 3)).view(N, K, -1)  # (N, K, C_shape)
        if self.colour_per_pixel:
            return self.colour_pixels(windows.reshape(N * K, *windows.shape[2:])).view(N, K, -1), \
                self.glimpse_category(shape)
        if self.colour_from_windows:
            col = self.colour_net(windows.reshape(N * K, *windows.shape[2:])).mean((2, 3)).view(N, K, -1)
            return self.glimpse_colour(col), self.glimpse_category(shape)
        return self.glimpse_colour(h_g), self.glimpse_category(shape)

    def keyframe_heads(self, h_g: torch.Tensor, windows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``glimpse_heads`` of the ``keyframe`` glimpse alone, all that ``agreement`` reads (inference skips
        the other K - 1 windows' category CNN): colour (N, C + 1) and category (N, Kc + 1) logits."""
        k = slice(self.k, self.k + 1)
        g_col, g_cat = self.glimpse_heads(h_g[:, k], windows[:, k])  # (N, 1, C + 1), (N, 1, Kc + 1)
        return g_col[:, 0], g_cat[:, 0]

    def agreement(self, g_colour, g_category, t_colour, t_category, visible: torch.Tensor) -> torch.Tensor:
        """``(a_colour, a_category)`` (N, 2) of the keyframe glimpse (of K: (N, K, C + 1), (N, K, Kc + 1),
        visible (N, K)) against the text (batch 1 or N)."""
        return self.keyframe_agreement(g_colour[:, self.k], g_category[:, self.k], t_colour, t_category,
                                       visible[:, self.k])

    def keyframe_agreement(self, g_colour, g_category, t_colour, t_category, visible: torch.Tensor) -> torch.Tensor:
        """``agreement`` from the keyframe glimpse's logits alone: (N, C + 1), (N, Kc + 1), visible (N,) -> (N, 2)."""
        out = []
        for g, t in ((g_colour, t_colour), (g_category, t_category)):
            p_g = torch.softmax(g, -1)[:, :-1]  # (N, C): "none" agrees with no value
            p_t = torch.softmax(t, -1)  # (1 or N, C)
            out.append(torch.log((p_g * p_t).sum(-1).clamp(min=AGREEMENT_FLOOR)))  # (N,)
        return torch.stack(out, -1) * visible[:, None].to(g_colour.dtype)  # (N, 2)


def _records(metadata: dict, key: str) -> dict[str, str]:
    """``metadata[key]``'s "name=value;..." records as a dict ({} without the key)."""
    return dict(item.split("=", 1) for item in metadata.get(key, "").split(";") if item)


def parse_objects_attr(metadata: dict) -> list[tuple[str, str, str, np.ndarray]]:
    """(name, colour, category, centre [m]) of every object a sample records (``objects_attr``: "name=colour,
    category;...", ``objects_xyz``: "name=x,y,z;..."); [] when it records none."""
    xyz = {k: np.array([float(v) for v in p.split(",")]) for k, p in _records(metadata, "objects_xyz").items()}
    out = []
    for item in metadata.get("objects_attr", "").split(";"):
        if item:
            name, attrs = item.split("=")
            colour, category = attrs.split(",")
            if name in xyz:
                out.append((name, colour, category, xyz[name]))
    return out


def parse_objects_radius(metadata: dict) -> dict[str, float]:
    """Footprint radius [m] of each object a sample records (``objects_radius``: "name=r;..."); {} without."""
    return {k: float(v) for k, v in _records(metadata, "objects_radius").items()}


def attribute_targets(metadata: list[dict], uv: torch.Tensor, cfg: AttributeConfig, glimpse: GlimpseConfig):
    """Targets of the four heads: glimpse colour and category (B, K) (``len(names)`` = none, ``IGNORE`` where a
    sample records no objects or an attribute outside the vocabulary) of each glimpse centre ``uv`` (B, K, 2);
    the text heads' (B, 2) from the instruction's target and reference (``IGNORE`` without one).

    ``cfg.glimpse_targets`` "nearest": the object whose centre projects nearest the glimpse centre, within half
    a window (``crop_frac / 2`` of the image height), else none. "footprint" (needs ``objects_radius``; an
    object without one is a point): with ``rho`` an object's footprint radius projected at its centre's depth
    and ``d`` its centre's distance from the glimpse centre, the glimpse names the object with the smallest
    ``d / rho`` among those with ``d <= max(rho, crop_frac / 4)``; it is none when every object has
    ``d - rho > crop_frac / 2`` (none reaches into the window), and ``IGNORE`` otherwise (a part of an object
    off the centre)."""
    B, K, _ = uv.shape
    colours = {c: i for i, c in enumerate(cfg.colours)}
    categories = {c: i for i, c in enumerate(cfg.categories)}
    g_col = torch.full((B, K), IGNORE, dtype=torch.long)
    g_cat = torch.full((B, K), IGNORE, dtype=torch.long)
    t_col = torch.full((B, 2), IGNORE, dtype=torch.long)  # the target's and the reference's
    t_cat = torch.full((B, 2), IGNORE, dtype=torch.long)
    H, W = glimpse.source_size
    aspect = W / H
    half = glimpse.crop_frac / 2
    footprint = cfg.glimpse_targets == "footprint"
    c0, R = camera_axes(glimpse.camera)
    F_cam = focal(glimpse.camera)
    uv_np = uv.detach().cpu().numpy()
    for b, m in enumerate(metadata):
        objs = parse_objects_attr(m)
        if not objs:
            continue
        for name, colour, category, _ in objs:
            for r, role in enumerate(("target", "reference")):
                if name == m.get(role):
                    t_col[b, r], t_cat[b, r] = colours.get(colour, IGNORE), categories.get(category, IGNORE)
        xyz = np.stack([o[3] for o in objs])  # (n, 3)
        centres, front = project_np(glimpse.camera, xyz, aspect)  # (n, 2)
        d = np.hypot((uv_np[b, :, None, 0] - centres[None, :, 0]) * aspect, uv_np[b, :, None, 1] - centres[None, :, 1])
        d[:, ~front] = np.inf  # (K, n) distances in units of the image height
        if footprint:
            radius = parse_objects_radius(m)
            depth = np.maximum((xyz - c0) @ R[2], 1e-6)  # (n,) along the camera's forward axis
            rho = F_cam * np.array([radius.get(o[0], 0.0) for o in objs]) / depth  # (n,) image heights
        for k in range(K):
            if footprint:
                on = d[k] <= np.maximum(rho, half / 2)
                j = int(np.argmin(np.where(on, d[k] / np.maximum(rho, 1e-9), np.inf))) if on.any() else -1
                if j < 0 and not (d[k] - rho > half).all():
                    continue  # part of an object in the window, off its centre: IGNORE
            else:
                j = int(np.argmin(d[k]))
                j = j if d[k, j] <= half else -1
            if j >= 0:
                g_col[b, k] = colours.get(objs[j][1], IGNORE)
                g_cat[b, k] = categories.get(objs[j][2], IGNORE)
            else:
                g_col[b, k], g_cat[b, k] = len(colours), len(categories)
    return g_col, g_cat, t_col, t_cat


def intent_targets(metadata: list[dict], labels: torch.Tensor,
                   cfg: AttributeConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Targets of the intent heads (B,) each: the text head's, every sample's instruction's intent
    (``intent_name``); the trajectory head's, the same where the trajectory achieved the instruction (label 1),
    else ``IGNORE`` (what a failed trajectory was doing is not recorded). An intent outside ``cfg.intents`` is
    ``IGNORE``."""
    index = {v: i for i, v in enumerate(cfg.intents)}
    text = torch.tensor([index.get(intent_name(m) or "", IGNORE) for m in metadata], dtype=torch.long)
    traj = torch.where(labels.to(torch.long).cpu() == 1, text, torch.full_like(text, IGNORE))
    return text, traj


def intent_loss(aux: dict, targets: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """The two intent heads' cross-entropies (each 0 when it has no target in the batch)."""
    loss = aux["text_intent"].new_zeros(())
    for logits, target in ((aux["text_intent"], targets[0]), (aux["trajectory_intent"], targets[1])):
        target = target.to(logits.device)
        if (target != IGNORE).any():
            loss = loss + F.cross_entropy(logits, target, ignore_index=IGNORE)
    return loss


def attribute_loss(aux: dict, targets) -> torch.Tensor:
    """Sum of the four heads' cross-entropies (each 0 when it has no target in the batch)."""
    g_col, g_cat, t_col, t_cat = (t.to(aux["glimpse_colour"].device) for t in targets)
    loss = aux["glimpse_colour"].new_zeros(())
    for logits, target in ((aux["glimpse_colour"], g_col), (aux["glimpse_category"], g_cat),
                           (aux["text_colour"], t_col[:, 0]), (aux["text_category"], t_cat[:, 0]),
                           (aux["reference_colour"], t_col[:, 1]), (aux["reference_category"], t_cat[:, 1])):
        if (target != IGNORE).any():
            loss = loss + F.cross_entropy(logits.reshape(-1, logits.shape[-1]), target.reshape(-1), ignore_index=IGNORE)
    return loss
