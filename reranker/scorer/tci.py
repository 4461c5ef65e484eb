"""Trimodal Cross-Integration (paper Sec. 4.3, Eqs. 8-10): two transformer decoders and a linear classifier.

Default ordering (Table 5 (iii))::

    h_it  = CrossAttn(h_trj, h_img)     # Eq. 8: trajectory queries attend to image tokens
    h_itl = CrossAttn(h_txt, h_it)      # Eq. 9: text queries attend to the image-aligned trajectory tokens
    p     = softmax(W_o h_itl + b_o)    # Eq. 10, after a masked mean over h_itl's tokens

Each ``CrossAttn`` is a pre-norm decoder layer (self-attention over its queries, cross-attention, FFN).
Token counts (the paper pools every modality; we keep sequences so that every key set has > 1 key):
``h_trj``: S = ceil(T / L) sub-trajectory tokens (4 for T = 64, L = 16); ``h_img``: P image tokens
(196 for the default CNN at 224x224, 256 for DINOv2 patch-14 at 224x224); ``h_txt``: the instruction's
word-piece tokens, at most ``max_text_tokens`` (typically 8-20).

Other orderings (Table 5): ``txt-img/trj-it`` -> ``h_it = CrossAttn(h_txt, h_img)``,
``h_itl = CrossAttn(h_trj, h_it)``; ``trj-txt/img-it`` -> ``h_it = CrossAttn(h_trj, h_txt)``,
``h_itl = CrossAttn(h_img, h_it)``. Without Eq. 8 (Table 4 (ii)) the trajectory is not pre-aligned with the
image: ``h_it`` is the concatenation of the ``h_trj`` and ``h_img`` tokens, so the text still sees both.

``prepare`` computes every part that does not depend on the trajectory (keys/values of the image or
text memory, the text or image queries' self-attention and projection, or all of Eq. 8 for ordering (i))
once per decision; ``forward`` runs the per-candidate rest with broadcasting from batch 1 to N.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

import torch
from torch import nn

from reranker.scorer.config import ModelConfig
from reranker.scorer.layers import DecoderLayer, Memory, Queries, masked_mean

T = TypeVar("T")


def _prepared(x: T | None) -> T:
    """A context field that ``TCI.prepare`` sets for this ordering."""
    assert x is not None, "the TCIContext lacks a field this ordering reads (TCI.prepare sets it)"
    return x


@dataclass
class TCIContext:
    """The trajectory-independent side of one or more decisions (batch 1 when shared by N candidates)."""

    # h_img, h_txt, txt_mask: None in a context rebuilt for the per-candidate branch (fast.context_from_tensors),
    # which reads none of them
    h_img: torch.Tensor | None  # (B_c, P, d')
    h_txt: torch.Tensor | None  # (B_c, S_txt, d')
    txt_mask: torch.Tensor | None  # (B_c, S_txt)
    mem_it: Memory | None = None  # keys/values of Eq. 8's memory when it is image or text
    q_itl: Queries | None = None  # Eq. 9's queries when they are text or image
    mem_itl: Memory | None = None  # Eq. 9's memory when it is trajectory-independent (ordering (i))
    glimpse_source: torch.Tensor | None = None  # (B_c, 3, H, W) the image glimpses are cut from (model.glimpse)
    text_attributes: tuple | None = None  # the target's and the reference's (colour (B_c, C), category (B_c, K))
    text_intent: torch.Tensor | None = None  # (B_c, n_intents) logits of the instruction's intent (attributes.intent)

    @property
    def batch_size(self) -> int:
        return _prepared(self.h_img).shape[0]


class TCI(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d, t = cfg.d_model, cfg.tci
        self.ordering, self.use_it = t.ordering, t.traj_image_cross_attention
        sa = t.decoder_self_attention
        self.dec_it = DecoderLayer(d, cfg.n_heads, cfg.d_ff, cfg.dropout, sa) if self.use_it else None  # Eq. 8
        self.dec_itl = DecoderLayer(d, cfg.n_heads, cfg.d_ff, cfg.dropout, sa)  # Eq. 9
        self.norm_out = nn.LayerNorm(d)
        self.W_o = nn.Linear(d, cfg.n_classes)  # Eq. 10 (W_o, b_o)

    def prepare(self, h_img: torch.Tensor, h_txt: torch.Tensor, txt_mask: torch.Tensor) -> TCIContext:
        ctx = TCIContext(h_img, h_txt, txt_mask)
        if not self.use_it:  # Table 4 (ii): memory = [h_trj; h_img]; the image part is shared
            ctx.q_itl = self.dec_itl.prepare_queries(h_txt, txt_mask)
            ctx.mem_it = self.dec_itl.prepare_memory(h_img, None)
        elif self.ordering == "trj-img/txt-it":
            ctx.mem_it = self._eq8().prepare_memory(h_img, None)
            ctx.q_itl = self.dec_itl.prepare_queries(h_txt, txt_mask)
        elif self.ordering == "txt-img/trj-it":
            h_it = self._eq8()(h_txt, txt_mask, h_img, None)  # (B_c, S_txt, d'): no trajectory involved
            ctx.mem_itl = self.dec_itl.prepare_memory(h_it, txt_mask)
        else:  # "trj-txt/img-it"
            ctx.mem_it = self._eq8().prepare_memory(h_txt, txt_mask)
            ctx.q_itl = self.dec_itl.prepare_queries(h_img, None)
        return ctx

    def _eq8(self) -> DecoderLayer:
        """Eq. 8's decoder, which exists with ``traj_image_cross_attention`` (``use_it``)."""
        return _prepared(self.dec_it)

    def forward(self, ctx: TCIContext, h_trj: torch.Tensor, seg_mask: torch.Tensor) -> torch.Tensor:
        """``h_trj`` (B, S, d'), ``seg_mask`` (B, S) with B = ctx batch or ctx batch 1 -> logits (B, 2)."""
        if not self.use_it:
            mem = self.dec_itl.prepare_memory(h_trj, seg_mask).concat(_prepared(ctx.mem_it))  # keys [h_trj; h_img]
            h_itl = self.dec_itl.finish(_prepared(ctx.q_itl), mem)  # (B, S_txt, d')
            pool_mask = _prepared(ctx.q_itl).mask
        elif self.ordering == "txt-img/trj-it":
            qs = self.dec_itl.prepare_queries(h_trj, seg_mask)
            h_itl = self.dec_itl.finish(qs, _prepared(ctx.mem_itl))  # (B, S, d')
            pool_mask = seg_mask
        else:
            dec_it, q_itl = self._eq8(), _prepared(ctx.q_itl)
            h_it = dec_it.finish(dec_it.prepare_queries(h_trj, seg_mask), _prepared(ctx.mem_it))  # (B, S, d')
            h_itl = self.dec_itl.finish(q_itl, self.dec_itl.prepare_memory(h_it, seg_mask))  # (B, S_q, d')
            pool_mask = q_itl.mask
        if pool_mask is not None:
            pool_mask = pool_mask.expand(h_itl.shape[0], -1)
        return self.W_o(self.norm_out(masked_mean(h_itl, pool_mask)))  # (B, 2)
