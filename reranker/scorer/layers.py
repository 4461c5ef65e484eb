"""Attention building blocks shared by MTF and TCI, with batch broadcasting for shared context.

``CrossAttn(X_a, X_b) = softmax(X_a W_q (X_b W_k)^T / sqrt(d_k)) X_b W_v`` (the paper's Eq. 9 definition),
multi-headed and followed by an output map ``W_o``. The fast path is ``F.scaled_dot_product_attention``;
``attention_ref`` is the naive softmax it is tested against.

Shared context: a decision has one image and one instruction for N candidate trajectories. Tensors of
the shared side have batch size 1; the per-candidate side has batch size N. ``attend`` handles the two
mixed cases without copying the shared side N times:

- queries per candidate (N), keys/values shared (1): the N query sets are one long query sequence of
  N*S_q rows against the single key set (each query attends independently, so this is exact);
- queries shared (1), keys/values per candidate (N): the queries are broadcast (an expand, no copy).

Decoder layers are split in three stages so that everything that does not depend on the candidate
(the memory's keys and values, or the queries' self-attention and projection) is computed once:
``prepare_queries`` -> ``prepare_memory`` -> ``finish``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


def attention_ref(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, key_mask: torch.Tensor | None) -> torch.Tensor:
    """Reference ``softmax(q k^T / sqrt(d_k)) v``; q (B, h, S_q, d_k), k/v (B, h, S_k, d_k), key_mask (B, S_k)."""
    scores = q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1])  # (B, h, S_q, S_k)
    if key_mask is not None:
        scores = scores.masked_fill(~key_mask[:, None, None, :], float("-inf"))
    return torch.softmax(scores, dim=-1) @ v  # (B, h, S_q, d_k)


def attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, key_mask: torch.Tensor | None) -> torch.Tensor:
    """Fast path of ``attention_ref`` with batch broadcasting between 1 and N (see module doc)."""
    Bq, Bk = q.shape[0], k.shape[0]
    if Bq != Bk and Bk == 1:  # shared keys: fold the N query sets into one sequence
        h, Sq, dk = q.shape[1:]
        qf = q.transpose(0, 1).reshape(1, h, Bq * Sq, dk)  # (1, h, N S_q, d_k)
        out = attend(qf, k, v, key_mask)  # (1, h, N S_q, d_k)
        return out.view(h, Bq, Sq, dk).transpose(0, 1)  # (N, h, S_q, d_k)
    if Bq != Bk and Bq == 1:
        q = q.expand(Bk, *q.shape[1:])  # (N, h, S_q, d_k), no copy
    mask = None if key_mask is None else key_mask[:, None, None, :]  # (B, 1, 1, S_k), True = attend
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)


def sinusoidal_positions(n: int, d: int, device: torch.device | None = None) -> torch.Tensor:
    """The transformer's fixed positional encoding (Vaswani et al.), shape (n, d)."""
    pos = torch.arange(n, device=device, dtype=torch.float32)[:, None]  # (n, 1)
    freq = torch.exp(torch.arange(0, d, 2, device=device, dtype=torch.float32) * (-math.log(10000.0) / d))
    pe = torch.zeros(n, d, device=device)
    pe[:, 0::2] = torch.sin(pos * freq)
    pe[:, 1::2] = torch.cos(pos * freq[: d // 2])
    return pe  # (n, d)


def masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean over dim 1 of ``x`` (B, S, d) over the positions where ``mask`` (B, S) is True."""
    if mask is None:
        return x.mean(1)
    m = mask.to(x.dtype)[..., None]  # (B, S, 1)
    return (x * m).sum(1) / m.sum(1).clamp(min=1.0)  # (B, d)


class MultiHeadAttention(nn.Module):
    """Projections of multi-head attention; ``W_k`` and ``W_v`` are fused into one ``W_kv``."""

    def __init__(self, d: int, n_heads: int) -> None:
        super().__init__()
        self.n_heads, self.d_k = n_heads, d // n_heads
        self.W_q = nn.Linear(d, d)
        self.W_kv = nn.Linear(d, 2 * d)
        self.W_o = nn.Linear(d, d)

    def heads(self, x: torch.Tensor) -> torch.Tensor:
        B, S, _ = x.shape
        return x.view(B, S, self.n_heads, self.d_k).transpose(1, 2)  # (B, h, S, d_k)

    def project_q(self, x: torch.Tensor) -> torch.Tensor:
        return self.heads(self.W_q(x))  # (B, h, S_q, d_k)

    def project_kv(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        k, v = self.W_kv(x).chunk(2, dim=-1)  # (B, S_k, d) each
        return self.heads(k), self.heads(v)  # (B, h, S_k, d_k) each

    def out(self, a: torch.Tensor) -> torch.Tensor:
        B, h, S, dk = a.shape
        return self.W_o(a.transpose(1, 2).reshape(B, S, h * dk))  # (B, S, d)

    def forward(self, x: torch.Tensor, mem: torch.Tensor, key_mask: torch.Tensor | None) -> torch.Tensor:
        return self.out(attend(self.project_q(x), *self.project_kv(mem), key_mask))


class FeedForward(nn.Module):
    def __init__(self, d: int, d_ff: int, dropout: float) -> None:
        super().__init__()
        self.lin1, self.lin2, self.drop = nn.Linear(d, d_ff), nn.Linear(d_ff, d), nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.lin2(self.drop(F.gelu(self.lin1(x))))


class EncoderLayer(nn.Module):
    """Pre-norm transformer encoder layer: ``x + SelfAttn(LN x)``, then ``x + FFN(LN x)``."""

    def __init__(self, d: int, n_heads: int, d_ff: int, dropout: float) -> None:
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.attn = MultiHeadAttention(d, n_heads)
        self.ffn = FeedForward(d, d_ff, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        h = self.norm1(x)  # (B, S, d)
        x = x + self.drop(self.attn(h, h, mask))
        return x + self.drop(self.ffn(self.norm2(x)))  # (B, S, d)


@dataclass
class Queries:
    """Candidate-independent part of a decoder's query side: the residual stream and the projected queries."""

    x: torch.Tensor  # (B, S_q, d) after the optional self-attention
    q: torch.Tensor  # (B, h, S_q, d_k)
    mask: torch.Tensor | None  # (B, S_q) valid query positions (used by pooling, not by attention)


@dataclass
class Memory:
    """A decoder's keys and values over its memory tokens."""

    k: torch.Tensor  # (B, h, S_k, d_k)
    v: torch.Tensor  # (B, h, S_k, d_k)
    mask: torch.Tensor | None  # (B, S_k) True = a real key

    def concat(self, other: Memory) -> Memory:
        """Keys of ``self`` followed by those of ``other`` (batch sizes broadcast from 1)."""
        B = max(self.k.shape[0], other.k.shape[0])

        def ex(t: torch.Tensor) -> torch.Tensor:
            return t.expand(B, *t.shape[1:])

        def mask(m: Memory) -> torch.Tensor:
            if m.mask is None:
                return torch.ones(B, m.k.shape[2], dtype=torch.bool, device=m.k.device)
            return ex(m.mask)

        return Memory(
            torch.cat([ex(self.k), ex(other.k)], 2), torch.cat([ex(self.v), ex(other.v)], 2),
            torch.cat([mask(self), mask(other)], 1),
        )


class DecoderLayer(nn.Module):
    """Pre-norm transformer decoder layer: [self-attn], ``CrossAttn(queries, memory)``, FFN; each residual."""

    def __init__(self, d: int, n_heads: int, d_ff: int, dropout: float, self_attention: bool) -> None:
        super().__init__()
        self.self_attn = EncoderSelfAttention(d, n_heads, dropout) if self_attention else None
        self.norm_q, self.norm_mem, self.norm_ff = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.cross = MultiHeadAttention(d, n_heads)
        self.ffn = FeedForward(d, d_ff, dropout)
        self.drop = nn.Dropout(dropout)

    def prepare_queries(self, x: torch.Tensor, mask: torch.Tensor | None) -> Queries:
        if self.self_attn is not None:
            x = self.self_attn(x, mask)  # (B, S_q, d)
        return Queries(x, self.cross.project_q(self.norm_q(x)), mask)

    def prepare_memory(self, mem: torch.Tensor, mask: torch.Tensor | None) -> Memory:
        return Memory(*self.cross.project_kv(self.norm_mem(mem)), mask)

    def finish(self, qs: Queries, mem: Memory) -> torch.Tensor:
        a = self.cross.out(attend(qs.q, mem.k, mem.v, mem.mask))  # (B, S_q, d), B = max(B_q, B_k)
        x = qs.x.expand(a.shape[0], *qs.x.shape[1:]) + self.drop(a)  # (B, S_q, d)
        return x + self.drop(self.ffn(self.norm_ff(x)))  # (B, S_q, d)

    def forward(self, x: torch.Tensor, x_mask: torch.Tensor | None, mem: torch.Tensor, mem_mask: torch.Tensor | None):
        return self.finish(self.prepare_queries(x, x_mask), self.prepare_memory(mem, mem_mask))


class EncoderSelfAttention(nn.Module):
    """``x + SelfAttn(LN x)``: the self-attention sub-layer of a decoder layer."""

    def __init__(self, d: int, n_heads: int, dropout: float) -> None:
        super().__init__()
        self.norm, self.attn, self.drop = nn.LayerNorm(d), MultiHeadAttention(d, n_heads), nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        h = self.norm(x)
        return x + self.drop(self.attn(h, h, mask))
