"""The PMAP network (MTF + TCI) and the scorer that turns one decision's inputs into p(aligned).

``PMAPModel`` is a pure ``nn.Module`` on tensors:

- ``encode_context(image, txt_tokens, txt_mask)`` -> ``TCIContext``: the image and text side (the trained
  CNN if configured, the projections to d', and the keys/values/queries over them), computed **once**
  per decision;
- ``score_candidates(ctx, x_trj, lengths)`` -> logits (N, 2): the per-candidate trajectory branch
  (MTF, the glimpse tokens when ``model.glimpse`` is on, then TCI against the shared context, broadcast
  from batch 1 to N);
- ``forward(image, txt_tokens, txt_mask, x_trj, lengths)``: training, one context per sample;
- ``score(...)``: one image + one instruction with N candidates -> p(aligned) (N,).

``image`` is either raw uint8 (B, H, W, 3) at ``input_image_size`` (with the trained CNN encoder) or a
frozen encoder's features (B, P, D) (then glimpses need the raw image as ``raw_image`` too). ``PMAPScorer``
adds the encoders, the feature cache and input validation on numpy inputs, and loads from a checkpoint.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import torch
from torch import nn

from reranker.errors import CheckpointError, InvalidInputError
from reranker.scorer.attributes import AttributeHeads
from reranker.scorer.checkpoint import check_fits, read_checkpoint
from reranker.scorer.config import ScorerConfig, WorkspaceConfig
from reranker.scorer.data import pad_trajectories, resize_images, validate_image
from reranker.scorer.encoders import (
    ConvImageEncoder,
    FeatureCache,
    FeatureExtractor,
    build_frozen_image_encoder,
    build_text_encoder,
)
from reranker.scorer.fast import OnnxCandidateGraph, OnnxDecisionGraph, resolve_backend
from reranker.scorer.glimpse import GlimpseEncoder
from reranker.scorer.hub import ScorerHubMixin
from reranker.scorer.layers import sinusoidal_positions
from reranker.scorer.lexicon import check_lexicon
from reranker.scorer.mtf import MTF
from reranker.scorer.tci import TCI, TCIContext
from reranker.trajectory import POS, J, as_batch


@dataclass(frozen=True)
class FeatureSpec:
    """Widths and token counts of the encoders' features (part of a checkpoint's identity)."""

    text_dim: int
    image_dim: int
    n_image_tokens: int
    text_encoder: str  # encoder names (with weight fingerprints)
    image_encoder: str


STD_FLOOR = 0.1


def as_lengths(lengths_or_mask: torch.Tensor, x_trj: torch.Tensor) -> torch.Tensor:
    """Lengths (N,) from lengths or from a (N, T_max) padding mask (True = real waypoint, left-aligned)."""
    if x_trj.ndim != 3 or x_trj.shape[-1] != J:
        raise InvalidInputError(f"trajectories must be (N, T_max, {J}); got {tuple(x_trj.shape)}")
    if x_trj.shape[0] == 0:
        raise InvalidInputError("empty batch: score at least one candidate")
    if lengths_or_mask.dtype == torch.bool:
        if lengths_or_mask.shape != x_trj.shape[:2]:
            raise InvalidInputError(f"mask must be (N, T_max) = {tuple(x_trj.shape[:2])}; got "
                                    f"{tuple(lengths_or_mask.shape)}")
        lengths = lengths_or_mask.sum(1)
    else:
        lengths = lengths_or_mask.long()
    if lengths.shape != x_trj.shape[:1] or int(lengths.min()) < 1 or int(lengths.max()) > x_trj.shape[1]:
        raise InvalidInputError(f"lengths must be (N,) in [1, T_max={x_trj.shape[1]}]; got {lengths.tolist()}")
    return lengths


def grid_shape(enc, n_tokens: int) -> tuple[int, int]:
    """(rows, cols) of the image-token grid (row-major; 1 x n when the count is not a grid)."""
    H, W = enc.image_size
    rows = max(1, round((n_tokens * H / W) ** 0.5))
    cols = n_tokens // rows
    if rows * cols != n_tokens:
        rows, cols = 1, n_tokens
    return rows, cols


def grid_positions(enc, n_tokens: int, d: int) -> torch.Tensor:
    """2-D sin-cos positions (n_tokens, d) of a square-ish token grid (row-major), as in ViT/MAE."""
    rows, cols = grid_shape(enc, n_tokens)
    r, c = torch.meshgrid(torch.arange(rows, dtype=torch.float32), torch.arange(cols, dtype=torch.float32),
                          indexing="ij")
    half = d // 2
    pr = sinusoidal_positions(rows, half)[r.long().flatten()]  # (P, d/2)
    pc = sinusoidal_positions(cols, d - half)[c.long().flatten()]  # (P, d/2)
    return torch.cat([pr, pc], 1)  # (P, d)


def init_weights(module: nn.Module, generator: torch.Generator) -> None:
    """LeCun-normal linear/conv weights (std = fan_in^-1/2, truncated at 2 std), zero biases, explicit generator."""
    for m in module.modules():
        if isinstance(m, (nn.Linear, nn.Conv2d)):
            std = m.weight[0].numel() ** -0.5
            nn.init.trunc_normal_(m.weight, std=std, a=-2 * std, b=2 * std, generator=generator)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


def workspace_channels(x_trj: torch.Tensor, ws: WorkspaceConfig) -> torch.Tensor:
    """``model.mtf.workspace``'s channels of raw waypoints ``x_trj`` (N, T, J) [m]: (N, T, 2), the depth below the
    table top and the horizontal distance beyond the reach, each in units of ``ws.scale_m`` (0 inside)."""
    p = x_trj[..., POS]  # (N, T, 3) the TCP position in the base frame
    below = torch.relu(ws.table_z_m - p[..., 2])
    beyond = torch.relu(torch.linalg.vector_norm(p[..., :2], dim=-1) - ws.reach_m)
    return torch.stack([below, beyond], -1) / ws.scale_m


class PMAPModel(nn.Module):
    traj_mean: torch.Tensor  # buffers, registered in __init__
    traj_std: torch.Tensor

    def __init__(self, cfg: ScorerConfig, spec: FeatureSpec, seed: int = 0) -> None:
        super().__init__()
        self.cfg, self.spec = cfg, spec
        g = torch.Generator().manual_seed(seed)
        d = cfg.model.d_model
        self.image_encoder = ConvImageEncoder(cfg.encoders) if cfg.encoders.image == "cnn" else None
        self.img_proj = nn.Linear(spec.image_dim, d)
        self.img_pos = nn.Parameter(torch.zeros(spec.n_image_tokens, d))  # learned positions of image tokens
        self.img_norm = nn.LayerNorm(d)
        self.txt_proj = nn.Linear(spec.text_dim, d)
        self.txt_norm = nn.LayerNorm(d)
        self.register_buffer("traj_mean", torch.zeros(J))  # (J,) input normalisation, set from training data
        self.register_buffer("traj_std", torch.ones(J))  # (J,)
        self.mtf = MTF(cfg.model, cfg.model.mtf.n_channels, g)
        self.glimpse = GlimpseEncoder(cfg.model.glimpse, d) if cfg.model.glimpse.enabled else None
        ac = cfg.model.attributes
        self.attributes = (AttributeHeads(ac, cfg.model.glimpse.keyframes, d, spec.text_dim, cfg.model.glimpse.patch_px)
                           if ac.enabled else None)
        self.tci = TCI(cfg.model)
        init_weights(self, g)
        if self.attributes is not None:
            self.attributes.reset(g)
        with torch.no_grad():  # start the learned image positions from a 2-D sin-cos grid
            self.img_pos.copy_(0.1 * grid_positions(cfg.encoders, spec.n_image_tokens, d))

    @property
    def input_image_size(self) -> tuple[int, int]:
        """(H, W) of the uint8 images ``encode_context`` takes (``ScorerConfig.input_image_size``)."""
        return self.cfg.input_image_size

    def set_trajectory_normalization(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Per-dimension ``(x - mean) / std`` applied to every trajectory (std floored at ``STD_FLOOR``)."""
        self.traj_mean.copy_(mean)
        self.traj_std.copy_(std.clamp(min=STD_FLOOR))

    # -- the shared (image, text) side --
    def encode_context(self, image: torch.Tensor, txt_tokens: torch.Tensor, txt_mask: torch.Tensor,
                       raw_image: torch.Tensor | None = None) -> TCIContext:
        """``image`` uint8 (B, H, W, 3) at ``input_image_size`` (with the trained CNN) or a frozen encoder's
        features (B, P, D); text (B, S, D_txt), (B, S) -> context. With glimpses ``image`` may also be given
        already resized to ``encoders.image_size`` (``resize_images``, as the trainer caches it) with the
        full-resolution ``raw_image`` beside it; a frozen encoder's features need ``raw_image`` too."""
        source = None
        if self.glimpse is not None:
            raw = image if raw_image is None else raw_image
            if raw.dtype != torch.uint8 or tuple(raw.shape[1:]) != (*self.input_image_size, 3):
                raise InvalidInputError(f"model.glimpse needs the uint8 (B, {self.input_image_size[0]}, "
                                        f"{self.input_image_size[1]}, 3) input image; got {raw.dtype} "
                                        f"{tuple(raw.shape)}")
            source = self.glimpse.prepare(raw)  # (B, 3, H, W)
            small = cast(tuple[int, int], tuple(self.cfg.encoders.image_size))
            if self.image_encoder is not None and tuple(image.shape[1:3]) != small:  # else resized already
                image = resize_images(image, small)
        feats = self.image_encoder(image) if self.image_encoder is not None else image  # (B, P, D_img)
        ctx = self.context_from_features(feats, txt_tokens, txt_mask)
        ctx.glimpse_source = source
        return ctx

    def context_from_features(self, feats: torch.Tensor, txt_tokens: torch.Tensor,
                              txt_mask: torch.Tensor) -> TCIContext:
        """The context from image-encoder features (B, P, D_img) (after the CNN, or a frozen encoder's)."""
        if feats.shape[1:] != (self.spec.n_image_tokens, self.spec.image_dim):
            raise InvalidInputError(
                f"image features must be (B, {self.spec.n_image_tokens}, {self.spec.image_dim}); got "
                f"{tuple(feats.shape)}"
            )
        h_img = self.img_norm(self.img_proj(feats) + self.img_pos)  # (B, P, d')
        h_txt = self.txt_norm(self.txt_proj(txt_tokens))  # (B, S, d')
        ctx = self.tci.prepare(h_img, h_txt, txt_mask)
        if self.attributes is not None:
            ctx.text_attributes = self.attributes.text_heads(h_txt, txt_mask, txt_tokens)  # target's, reference's
            if self.attributes.intent is not None:
                ctx.text_intent = self.attributes.intent.text_logits(h_txt, txt_mask)  # (B, n_intents)
        return ctx

    # -- the per-candidate side --
    def trajectory_tokens(self, ctx: TCIContext, x_trj: torch.Tensor, lengths: torch.Tensor):
        """MTF's sub-trajectory tokens, then the glimpse tokens when enabled: ``h_trj`` (N, S [+ K], d'), its
        mask (N, S [+ K]) and the glimpse outputs (``h_g`` (N, K, d'), visible (N, K), ``uv`` (N, K, 2), the
        windows (N, K, 3, p, p)) or None; ``x_trj`` (N, T_max, J) raw, ``lengths`` (N,)."""
        x = (x_trj - self.traj_mean) / self.traj_std  # (N, T_max, J)
        ws = self.cfg.model.mtf.workspace
        if ws.enabled:
            x = torch.cat([x, workspace_channels(x_trj, ws)], -1)  # (N, T_max, J + 2)
        h_trj, mask = self.mtf(x, lengths)  # (N, S, d'), (N, S)
        glimpses = None
        if self.glimpse is not None:
            if ctx.glimpse_source is None:
                raise InvalidInputError("model.glimpse is on but the context holds no image to crop from")
            glimpses = self.glimpse(ctx.glimpse_source, x_trj, lengths)  # (N, K, d'), (N, K), (N, K, 2), windows
            h_trj, mask = torch.cat([h_trj, glimpses[0]], 1), torch.cat([mask, glimpses[1]], 1)
        return h_trj, mask, glimpses

    def _logits(self, ctx: TCIContext, x_trj: torch.Tensor, lengths: torch.Tensor,
                true_colours: torch.Tensor | None = None) -> tuple[torch.Tensor, dict]:
        """Logits (N, 2) and the auxiliary outputs (the attribute heads' logits, the glimpses' ``uv``);
        ``true_colours`` (N, 3): the channel order that undoes a training permutation of ``ctx``'s image."""
        lengths = as_lengths(lengths, x_trj)
        h_trj, mask, glimpses = self.trajectory_tokens(ctx, x_trj, lengths)
        logits = self.tci(ctx, h_trj, mask)  # (N, 2)
        aux: dict = {}
        if self.attributes is not None:
            h_g, visible, uv, windows = glimpses
            if true_colours is not None:  # resampling is per channel, so the windows' colours permute back
                windows = torch.gather(windows, 2, true_colours[:, None, :, None, None].expand_as(windows))
            g_col, g_cat = self.attributes.glimpse_heads(h_g, windows)  # (N, K, C + 1), (N, K, Kc + 1)
            assert ctx.text_attributes is not None  # encode_context sets them when the heads exist
            (t_col, t_cat), ref = ctx.text_attributes  # the target's (B_c, C), (B_c, Kc); the reference's
            if self.cfg.model.attributes.head_gradients == "own":  # the heads learn from their own targets only
                agree = self.attributes.agreement(g_col.detach(), g_cat.detach(), t_col.detach(), t_cat.detach(),
                                                  visible)  # (N, 2), the same values
            else:
                agree = self.attributes.agreement(g_col, g_cat, t_col, t_cat, visible)  # (N, 2)
            p_drop = self.cfg.model.attributes.main_dropout
            if self.training and p_drop > 0:  # these samples' logits are the gate's alone (torch's RNG)
                keep = (torch.rand(logits.shape[0], device=logits.device) >= p_drop).to(logits.dtype)
                logits = logits * keep[:, None]
            logits = logits + self.attributes.gate(agree)
            aux = {"glimpse_colour": g_col, "glimpse_category": g_cat, "text_colour": t_col, "text_category": t_cat,
                   "reference_colour": ref[0], "reference_category": ref[1], "glimpse_uv": uv, "agreement": agree}
            if self.attributes.intent is not None:
                a_int, traj_intent = self._intent(ctx, h_trj, mask, glimpses)
                logits = logits + self.attributes.intent.gate(a_int)
                aux.update(text_intent=ctx.text_intent, trajectory_intent=traj_intent, intent_agreement=a_int)
        return logits, aux

    def score_candidates(self, ctx: TCIContext, x_trj: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """``x_trj`` (N, T_max, J), ``lengths`` (N,) or a mask (N, T_max) against ``ctx`` of batch 1 or N
        -> logits (N, 2).

        The inference graph (``_branch_logits``): the attribute heads run on the keyframe glimpse only, all that
        the logits read (``forward`` computes them for all K, as training needs; ``tests/test_scorer_fast.py``
        compares the two)."""
        return self._branch_logits(ctx, x_trj, as_lengths(lengths, x_trj))

    def _branch_logits(self, ctx: TCIContext, x_trj: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """``score_candidates`` on validated ``lengths`` (N,): the graph ``fast.OnnxCandidateGraph`` exports."""
        h_trj, mask, glimpses = self.trajectory_tokens(ctx, x_trj, lengths)
        logits = self.tci(ctx, h_trj, mask)  # (N, 2)
        if self.attributes is not None:
            h_g, visible, _, windows = glimpses
            g_col, g_cat = self.attributes.keyframe_heads(h_g, windows)  # (N, C + 1), (N, Kc + 1)
            assert ctx.text_attributes is not None  # encode_context sets them when the heads exist
            (t_col, t_cat), _ = ctx.text_attributes  # the target's (B_c, C), (B_c, Kc)
            agree = self.attributes.keyframe_agreement(g_col, g_cat, t_col, t_cat, visible[:, self.attributes.k])
            logits = logits + self.attributes.gate(agree)  # (N, 2)
            if self.attributes.intent is not None:
                logits = logits + self.attributes.intent.gate(self._intent(ctx, h_trj, mask, glimpses)[0])
        return logits

    def _intent(self, ctx: TCIContext, h_trj: torch.Tensor, mask: torch.Tensor, glimpses) -> tuple[torch.Tensor,
                                                                                                 torch.Tensor]:
        """The intent agreement (N, 1) and the trajectory's intent logits (N, n) from MTF's own tokens (the
        glimpse tokens after them left out: the trajectory head reads no image)."""
        assert self.attributes is not None and self.attributes.intent is not None
        if ctx.text_intent is None:
            raise InvalidInputError("model.attributes.intent is on but the context holds no instruction intent")
        S = h_trj.shape[1] - (0 if glimpses is None else glimpses[0].shape[1])
        traj = self.attributes.intent.trajectory_logits(h_trj[:, :S], mask[:, :S])  # (N, n)
        return self.attributes.intent.agreement(traj, ctx.text_intent), traj

    def forward(self, image, txt_tokens, txt_mask, x_trj, lengths, raw_image=None, with_aux: bool = False):
        """Training: one context per sample; all batch sizes B. Returns logits (B, 2), and with ``with_aux``
        the auxiliary outputs too (so that a DDP-wrapped model can be asked for them)."""
        true_colours = None
        if self.training and self.attributes is not None and self.cfg.model.attributes.colour_invariant:
            order, true_colours = random_channel_orders(image.shape[0], image.device)  # (B, 3) each
            image = permute_channels(image, order)
            raw_image = None if raw_image is None else permute_channels(raw_image, order)
        ctx = self.encode_context(image, txt_tokens, txt_mask, raw_image)
        logits, aux = self._logits(ctx, x_trj, lengths, true_colours)
        return (logits, aux) if with_aux else logits

    def score(self, image, txt_tokens, txt_mask, x_trj, lengths, raw_image=None) -> torch.Tensor:
        """One decision: image (1, ...) and text (1, S, D) shared by N candidates -> p(aligned) (N,)."""
        if image.shape[0] != 1 or txt_tokens.shape[0] != 1:
            raise InvalidInputError("score() takes one image and one instruction (batch 1) with N candidates")
        logits = self.score_candidates(self.encode_context(image, txt_tokens, txt_mask, raw_image), x_trj, lengths)
        return torch.softmax(logits, -1)[:, 1]  # (N,)


CHANNEL_ORDERS = torch.tensor(list(itertools.permutations(range(3))))  # (6, 3)


def random_channel_orders(batch: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """One of the 6 colour-channel orders per sample (torch's RNG, which training seeds) and its inverse:
    (B, 3), (B, 3) with ``permute_channels(permute_channels(x, order), inverse) == x``."""
    order = CHANNEL_ORDERS[torch.randint(len(CHANNEL_ORDERS), (batch,))]
    return order.to(device), torch.argsort(order, -1).to(device)


def permute_channels(images: torch.Tensor, order: torch.Tensor) -> torch.Tensor:
    """Channel-last images (B, H, W, 3) with each sample's channels taken in ``order`` (B, 3)."""
    if images.ndim != 4 or images.shape[-1] != 3:
        raise InvalidInputError(f"attributes.colour_invariant needs (B, H, W, 3) images; got {tuple(images.shape)} "
                                "(a frozen image encoder's features cannot be colour-permuted)")
    return torch.gather(images, 3, order[:, None, None, :].expand_as(images))


def feature_spec(cfg: ScorerConfig, extractor: FeatureExtractor) -> FeatureSpec:
    if extractor.image_encoder is None:
        cnn = ConvImageEncoder(cfg.encoders)
        image_dim, n_tok, image_name = cnn.dim, cnn.num_tokens, cnn.name
    else:
        enc = extractor.image_encoder
        image_dim, n_tok, image_name = enc.dim, enc.num_tokens, enc.name
    return FeatureSpec(extractor.text_encoder.dim, image_dim, n_tok, extractor.text_encoder.name, image_name)


def build_extractor(cfg: ScorerConfig, cache_dir: str | Path | None = None, *,
                    trust_remote_code: bool = False) -> FeatureExtractor:
    """The encoders of ``cfg`` with a feature cache (``cache_dir`` or ``cfg.encoders.cache_dir``);
    ``trust_remote_code``: the caller's permission for a text encoder folder to run its own code."""
    cache = FeatureCache(cache_dir if cache_dir is not None else cfg.encoders.cache_dir)
    return FeatureExtractor(build_text_encoder(cfg.encoders, trust_remote_code=trust_remote_code),
                            build_frozen_image_encoder(cfg.encoders), cache, cfg.encoders.lexicon)


def load_model(path: str | Path, *, expected: ScorerConfig | None = None, strict_encoders: bool = True):
    """-> (cfg, build(spec) -> PMAPModel with the weights of the checkpoint ``path`` loaded).

    ``expected``: refuse a checkpoint whose architecture differs from this config (``read_checkpoint``).
    ``build`` checks that the live encoders' ``FeatureSpec`` equals the stored one (names carry weight
    fingerprints; pass ``strict_encoders=False`` to accept other encoder weights of the same widths).
    """
    path = Path(path)
    cfg, stored, tensors = read_checkpoint(path, expected=expected)
    try:
        stored_spec = FeatureSpec(**stored)
    except TypeError as e:
        raise CheckpointError(f"checkpoint {path} has no valid feature_spec: {e}") from e

    def build(spec: FeatureSpec) -> PMAPModel:
        fields = (("text_dim", "image_dim", "n_image_tokens")
                  + (("text_encoder", "image_encoder") if strict_encoders else ()))
        bad = [f"{f}: checkpoint {getattr(stored_spec, f)!r} vs now {getattr(spec, f)!r}"
               for f in fields if getattr(stored_spec, f) != getattr(spec, f)]
        if bad:
            raise CheckpointError(f"checkpoint {path} was trained on other encoder features: {bad}")
        # The config is checked against the weights on the meta device first (no memory): a config that asks
        # for a far larger model than the file holds is refused before anything that size is allocated.
        with torch.device("meta"):
            probe = PMAPModel(cfg, stored_spec).state_dict()
        check_fits(path, probe, tensors)
        model = PMAPModel(cfg, stored_spec)
        check_fits(path, model.state_dict(), tensors)
        model.load_state_dict(tensors)
        return model

    return cfg, build


class PMAPScorer(ScorerHubMixin):
    """Scores N candidate trajectories for one (image, instruction): the public inference API.

    ``from_pretrained`` / ``save_pretrained`` / ``push_to_hub``: Hugging Face conventions (``reranker.scorer.hub``)."""

    def __init__(self, model: PMAPModel, extractor: FeatureExtractor, device: str | torch.device = "cpu",
                 backend: str = "auto") -> None:
        """``backend`` of the per-candidate branch (``reranker.scorer.fast``): ``eager`` (PyTorch, the
        reference), ``onnx`` (ONNX Runtime, CPU; the ``[onnx]`` extra) or ``auto`` (onnx when installed)."""
        self.model = model.to(device).eval()
        self.extractor = extractor.to(device)
        self.device = torch.device(device)
        self.image_size = model.input_image_size
        self.backend = resolve_backend(backend) if self.device.type == "cpu" else "eager"
        self._graph = OnnxCandidateGraph(self.model) if self.backend == "onnx" else None
        self._decision = OnnxDecisionGraph(self.model) if self.backend == "onnx" else None

    @classmethod
    def from_checkpoint(cls, path: str | Path, *, device: str = "cpu", cache_dir: str | Path | None = None,
                        trust_remote_code: bool = False, backend: str = "auto") -> PMAPScorer:
        cfg, model_state = load_model(path)
        extractor = build_extractor(cfg, cache_dir, trust_remote_code=trust_remote_code)
        model = model_state(feature_spec(cfg, extractor))
        return cls(model, extractor, device, backend)

    @property
    def lexicon(self) -> dict[str, str]:
        """The object lexicon the instructions are read through (``reranker.scorer.lexicon``): the
        checkpoint's, plus what ``extend_lexicon`` added."""
        return dict(self.extractor.lexicon)

    def extend_lexicon(self, entries: Mapping[str, str]) -> None:
        """Say how objects look that the checkpoint's lexicon does not name (``{"sprite can": "green sprite
        can"}``), or replace an entry; no retraining. A name the lexicon has in another case is replaced;
        ``save_pretrained`` saves the extended lexicon with the weights."""
        new = check_lexicon(entries, where="extend_lexicon")
        kept = {k: v for k, v in self.extractor.lexicon.items() if k.lower() not in {n.lower() for n in new}}
        self.extractor.lexicon = check_lexicon({**kept, **new})
        self.model.cfg.encoders.lexicon = dict(self.extractor.lexicon)

    def context(self, image: np.ndarray, instruction: str) -> TCIContext:
        """The shared side of one decision, reusable across calls of ``score_with_context``."""
        img = torch.from_numpy(validate_image(image, self.image_size))[None]  # (1, H, W, 3)
        txt, txt_mask = self.extractor.text([instruction])  # (1, S, D), (1, S)
        with torch.inference_mode():
            return self.model.encode_context(
                self.extractor.image(img).to(self.device), txt.to(self.device), txt_mask.to(self.device),
                img.to(self.device),
            )

    def score_with_context(self, ctx: TCIContext, candidates: Sequence[np.ndarray] | np.ndarray) -> np.ndarray:
        x, lengths = pad_trajectories(as_batch(candidates))  # (N, T_max, 8), (N,)
        x, lengths = x.to(self.device), as_lengths(lengths, x).to(self.device)
        with torch.inference_mode():
            if self._graph is not None and self._graph.supports(ctx, x):
                logits = self._graph(ctx, x, lengths)  # (N, 2), the same graph on ONNX Runtime
            else:
                logits = self.model.score_candidates(ctx, x, lengths)
        return torch.softmax(logits.float(), -1)[:, 1].cpu().numpy()  # (N,)

    def score(self, image: np.ndarray, instruction: str, candidates: Sequence[np.ndarray] | np.ndarray) -> np.ndarray:
        """p(aligned) for each candidate: ``image`` uint8 (H, W, 3), ``candidates`` N trajectories (T_i, 8)."""
        return self.prepare_score(image, instruction, candidates)()

    def prepare_score(self, image: np.ndarray, instruction: str,
                      candidates: Sequence[np.ndarray] | np.ndarray) -> Callable[[], np.ndarray]:
        """``score`` in two halves: validates and prepares the inputs now (on the caller's thread) and returns
        the call that computes p(aligned) (N,). With the ONNX backend and the trained CNN that call is one ONNX
        Runtime run of the whole decision (``fast.OnnxDecisionGraph``), which holds no interpreter lock, so it
        runs beside Python work on another thread at full speed; otherwise it is ``score_with_context``."""
        img = torch.from_numpy(validate_image(image, self.image_size))[None]  # (1, H, W, 3)
        cands = as_batch(candidates)
        x, lengths = pad_trajectories(cands)  # (N, T_max, 8), (N,)
        x, lengths = x.to(self.device), as_lengths(lengths, x).to(self.device)
        txt, txt_mask = self.extractor.text([instruction])  # (1, S, D), (1, S); validates the instruction
        if self._decision is not None and self._decision.supports(x):
            small, raw = self.decision_images(img)
            with torch.inference_mode():
                run = self._decision.prepare(small, txt, txt_mask, x, lengths, raw)
            if run is not None:
                return lambda: _p_aligned(run())
        return lambda: self.score_with_context(self.context(image, instruction), cands)

    def decision_images(self, img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``OnnxDecisionGraph``'s two image inputs from the validated uint8 input ``img`` (1, H, W, 3): the CNN's
        (resized to ``encoders.image_size`` when the glimpses crop from the full-resolution one, as
        ``encode_context`` would) and the full-resolution image for the glimpses (None without them)."""
        if self.model.glimpse is None:
            return img, None
        return resize_images(img, tuple(self.model.cfg.encoders.image_size)), img


def _p_aligned(logits: np.ndarray) -> np.ndarray:
    """softmax(logits)[:, 1] of (N, 2) float32 logits, in numpy (as ``torch.softmax`` computes it: shifted by the
    row's max), so the scorer thread's run needs no PyTorch operator."""
    z = logits - logits.max(axis=1, keepdims=True)
    e = np.exp(z)
    return (e[:, 1] / e.sum(axis=1)).astype(np.float32)
