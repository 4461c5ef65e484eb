"""Multi-Level Trajectory Fusion (paper Sec. 4.2): x_trj (B, T, J) -> h_trj (B, S, d').

- **S4 module**: the N S4 blocks of ``s4.py`` over the whole trajectory (per step, causal), then average
  pooling and a linear map to d'. To keep a token sequence (an attention over one key is the identity),
  the average pooling is taken over each sub-trajectory window of L steps instead of the whole
  trajectory: ``h_s4`` has one token per sub-trajectory, each summarising the S4 output of its window
  (which, being causal, carries the whole trajectory up to that window).
- **Transformer encoder**: ``x_trj`` is split every L steps into ``S = ceil(T / L)`` sub-trajectory tokens
  (L J values each), embedded by a linear map, given sinusoidal positions and passed through M
  pre-norm encoder layers: ``h_trm`` (B, S, d').
- **Fusion**: ``h_trj = CrossAttn(h_trm, h_s4)``: each sub-trajectory token queries the S4 tokens
  (a decoder layer without self-attention: cross-attention, FFN, residuals).

Default L = 16: a T = 64 trajectory gives S = 4 tokens. A T that is not a multiple of L is padded to
``S L`` by repeating its last waypoint (the robot holds its final pose), so the last sub-trajectory token
is complete and the result depends only on the T real waypoints; positions beyond that, which exist
only because of batch padding, are masked (``seg_mask``) and never read.

Ablations (Table 3): S4 only -> ``h_trj = h_s4``; transformer only -> ``h_trj = h_trm``; neither -> a
fully connected layer on each sub-trajectory token (model (iv)).
"""

from __future__ import annotations

import torch
from torch import nn

from reranker.scorer.config import ModelConfig
from reranker.scorer.layers import DecoderLayer, EncoderLayer, sinusoidal_positions
from reranker.scorer.s4 import S4Stack


def pad_to_segments(x_trj: torch.Tensor, lengths: torch.Tensor, L: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Edge-pad every trajectory after its ``length`` waypoints to ``S L`` steps; return it and ``seg_mask``.

    ``x_trj`` (B, T_max, J), ``lengths`` (B,) -> (B, S L, J) with ``S = ceil(T_max / L)``, and (B, S) bool.
    Values of ``x_trj`` beyond each length are never read.
    """
    B, T_max, J = x_trj.shape
    S = -(-T_max // L)
    t = torch.arange(S * L, device=x_trj.device)  # (S L,)
    idx = torch.minimum(t[None, :], (lengths - 1)[:, None])  # (B, S L)
    x = torch.gather(x_trj, 1, idx[..., None].expand(B, S * L, J))  # (B, S L, J)
    seg_mask = torch.arange(S, device=x_trj.device)[None, :] * L < lengths[:, None]  # (B, S)
    return x, seg_mask


class MTF(nn.Module):
    """Multi-Level Trajectory Fusion module; see the module docstring for the token layout."""

    def __init__(self, cfg: ModelConfig, J: int, generator: torch.Generator) -> None:
        super().__init__()
        m, d = cfg.mtf, cfg.d_model
        self.L, self.use_s4, self.use_trm = m.segment_length, m.use_s4, m.use_transformer
        if self.use_s4:
            self.s4 = S4Stack(J, m.s4, cfg.dropout, generator)
            self.s4_out = nn.Linear(self.s4.n_channels, d)  # "average pooling and a linear map to d'"
            self.s4_norm = nn.LayerNorm(d)
        if self.use_trm:
            self.embed = nn.Linear(self.L * J, d)
            self.encoder = nn.ModuleList(EncoderLayer(d, cfg.n_heads, cfg.d_ff, cfg.dropout) for _ in range(m.n_layers))
            self.trm_norm = nn.LayerNorm(d)
        if self.use_s4 and self.use_trm:
            self.fuse = DecoderLayer(d, cfg.n_heads, cfg.d_ff, cfg.dropout, self_attention=False)
        if not (self.use_s4 or self.use_trm):  # Table 3 (iv): a fully connected layer weighs the trajectory
            self.fc = nn.Sequential(nn.Linear(self.L * J, d), nn.GELU(), nn.Linear(d, d))
        self.out_norm = nn.LayerNorm(d)

    def forward(self, x_trj: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x_trj`` (B, T_max, J), ``lengths`` (B,) -> ``h_trj`` (B, S, d'), ``seg_mask`` (B, S)."""
        x, seg_mask = pad_to_segments(x_trj, lengths, self.L)  # (B, S L, J), (B, S)
        B, SL, J = x.shape
        S = SL // self.L
        pos = sinusoidal_positions(S, self.out_norm.normalized_shape[0], x.device)  # (S, d')
        tokens = x.reshape(B, S, self.L * J)  # (B, S, L J): x'_trj, one sub-trajectory per token
        if self.use_s4:
            h = self.s4(x)  # (B, S L, N_c) per step
            step_mask = torch.arange(SL, device=x.device)[None, :] < lengths[:, None]  # (B, S L)
            w = step_mask.to(h.dtype).view(B, S, self.L, 1)  # (B, S, L, 1)
            pooled = (h.view(B, S, self.L, -1) * w).sum(2) / w.sum(2).clamp(min=1.0)  # (B, S, N_c)
            h_s4 = self.s4_norm(self.s4_out(pooled) + pos)  # (B, S, d')
        if self.use_trm:
            h = self.embed(tokens) + pos  # (B, S, d')
            for layer in self.encoder:
                h = layer(h, seg_mask)  # (B, S, d')
            h_trm = self.trm_norm(h)  # (B, S, d')
        if self.use_s4 and self.use_trm:
            h_trj = self.fuse(h_trm, seg_mask, h_s4, seg_mask)  # (B, S, d') = CrossAttn(h_trm, h_s4)
        elif self.use_s4:
            h_trj = h_s4
        elif self.use_trm:
            h_trj = h_trm
        else:
            h_trj = self.fc(tokens) + pos  # (B, S, d')
        return self.out_norm(h_trj), seg_mask
