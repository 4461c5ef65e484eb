"""S4 blocks of the MTF module (paper Sec. 4.2.1, Eqs. 2-6), in the diagonal S4D form.

Parameterisation (documented choice): **S4D-Lin** (Gu et al. 2022, "On the parameterization and
initialization of diagonal state space models"), i.e. a complex diagonal ``A`` with
``A_n = -1/2 + i pi n`` for the ``H/2`` modes of each channel, learned in optimisation space as
``log_A_real`` and ``A_imag``; a learned step ``Delta = exp(log_dt)`` per channel, log-uniform in
``[dt_min, dt_max]``. Why: (1) with a diagonal ``A`` the zero-order hold of Eq. 3 has the closed form
``A_bar = exp(Delta A)``, ``B_bar = (exp(Delta A) - 1) / A * B`` and the kernel of Eq. 4 is a Vandermonde
product, so the convolutional path is a few lines and exactly testable against the recurrence;
(2) S4D-Lin matches S4 (HiPPO-LegS) on the benchmarks of the S4D paper while being simpler; its
frequencies ``pi n`` cover the short horizons (T ~ 16-256 waypoints) of a trajectory evenly, while
S4D-Inv concentrates them at low frequencies for very long sequences. ``init: s4d-inv`` is available.

The state is complex with implicit conjugate pairs, so a channel with ``H/2`` complex modes is a real
SSM of state size ``H`` and every output is ``2 Re(...)``.

Multi-channel form (Eq. 6): for ``N_c`` channels, ``A_bar'`` and ``B_bar'`` are block-diagonal (each
channel has its own state) while ``C'`` (N_c x H N_c) and ``D'`` (N_c x N_c) are full, which mixes the
channels; every block then applies a linear mixing map (the paper's last sentence of Sec. 4.2.1).

Kernel (Eqs. 4-5): ``K_bar[o, i, k] = 2 Re(sum_n C'[o, i, n] A_bar[i, n]^k B_bar[i, n])`` and
``y[:, o, t] = sum_i sum_{k <= t} K_bar[o, i, k] x[:, i, t - k] + sum_i D'[o, i] x[:, i, t]``.
Note: Eq. 4 as printed adds ``D`` to every kernel tap, which contradicts Eq. 3 (``y_k = C h_k + D x_k``);
we follow Eq. 3, where ``D`` is the lag-0 skip term, so that the convolution equals the recurrence.

Fast paths: a Toeplitz GEMM (``x (B, J T) @ W (J T, J T)``) for short sequences, an FFT convolution for
long ones. The reference is ``ssm_recurrence_ref``: Eq. 6 with the dense ``A_bar', B_bar', C', D'``
stepped in a Python loop. ``tests/test_scorer_s4.py`` compares them.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from reranker.scorer.config import S4Config


class S4DKernel(nn.Module):
    """Eq. 6 SSM over ``n_channels`` channels (state ``H`` per channel): kernel, convolution, recurrence."""

    def __init__(self, n_channels: int, cfg: S4Config, generator: torch.Generator) -> None:
        super().__init__()
        Nc, Hc = n_channels, cfg.d_state // 2
        self.cfg = cfg
        u = torch.rand(Nc, generator=generator)
        self.log_dt = nn.Parameter(u * (math.log(cfg.dt_max) - math.log(cfg.dt_min)) + math.log(cfg.dt_min))  # (Nc,)
        n = torch.arange(Hc, dtype=torch.float32)
        if cfg.init == "s4d-lin":
            A_imag = math.pi * n  # (Hc,)
        else:  # s4d-inv
            A_imag = (cfg.d_state / math.pi) * (cfg.d_state / (2 * n + 1) - 1)
        self.log_A_real = nn.Parameter(torch.full((Nc, Hc), math.log(0.5)))  # A_re = -exp(.) = -1/2
        self.A_imag = nn.Parameter(A_imag.expand(Nc, Hc).clone())  # (Nc, Hc)
        self.B = nn.Parameter(torch.stack([torch.ones(Nc, Hc), torch.zeros(Nc, Hc)], -1))  # (Nc, Hc, 2) re/im
        C = torch.randn(Nc, Nc, Hc, 2, generator=generator) * math.sqrt(0.5 / Nc)
        self.C = nn.Parameter(C)  # (Nc_out, Nc_in, Hc, 2): C' of Eq. 6, full over channels
        self.D = nn.Parameter(torch.randn(Nc, Nc, generator=generator) / math.sqrt(Nc))  # (Nc_out, Nc_in): D'
        self._cache: tuple | None = None  # inference-time (key, (K, W)); see _kernel_and_weight

    def discretize(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Zero-order hold (Eq. 3): ``A_bar = exp(Delta A)``, ``B_bar = (Delta A)^-1 (exp(Delta A) - I) Delta B``."""
        dt = torch.exp(self.log_dt)  # (Nc,)
        A = torch.complex(-torch.exp(self.log_A_real), self.A_imag)  # (Nc, Hc)
        dtA = dt[:, None] * A  # (Nc, Hc)
        A_bar = torch.exp(dtA)  # (Nc, Hc)
        B_bar = (A_bar - 1.0) / A * torch.view_as_complex(self.B)  # (Nc, Hc); diagonal A: (dtA)^-1 (e^dtA - 1) dt B
        return dtA, A_bar, B_bar

    def kernel(self, T: int) -> torch.Tensor:
        """Eq. 4 kernel ``K_bar[o, i, k] = 2 Re(sum_n C'[o, i, n] A_bar[i, n]^k B_bar[i, n])``, shape (Nc, Nc, T)."""
        dtA, _, B_bar = self.discretize()
        k = torch.arange(T, device=dtA.device, dtype=torch.float32)  # (T,)
        powers = torch.exp(dtA[..., None] * k)  # (Nc_in, Hc, T) = A_bar^k, the Vandermonde matrix
        CB = torch.view_as_complex(self.C) * B_bar  # (Nc_out, Nc_in, Hc)
        return 2.0 * torch.einsum("oin,ink->oik", CB, powers).real  # (Nc_out, Nc_in, T)

    def forward(self, x: torch.Tensor, mode: str | None = None) -> torch.Tensor:
        """Eq. 5: ``y = x * K_bar + D' x`` for ``x`` (B, T, Nc); causal, so padding after T never leaks back."""
        T = x.shape[1]
        mode = mode or self.cfg.conv_mode
        if mode == "auto":
            mode = "toeplitz" if T <= self.cfg.toeplitz_max_len else "fft"
        if mode == "recurrent":
            return ssm_recurrence_ref(x, *self.discretize()[1:], torch.view_as_complex(self.C), self.D)
        if mode not in ("toeplitz", "fft"):
            raise ValueError(f"unknown S4 mode {mode!r}; use toeplitz, fft or recurrent")
        K, W = self._kernel_and_weight(T, mode)  # (Nc, Nc, T), (Nc T, Nc T) or None
        y = toeplitz_conv(x, K, W) if mode == "toeplitz" else fft_conv(x, K)
        return y + x @ self.D.T  # (B, T, Nc)

    def _kernel_and_weight(self, T: int, mode: str) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The kernel (and Toeplitz matrix), cached across calls while gradients are off: they depend on
        the parameters only, which is what makes scoring many batches cheap. The cache key holds the
        parameters' version counters, so an optimiser step or ``load_state_dict`` invalidates it."""
        key = (T, mode, self.log_dt.device, tuple(p._version for p in self.parameters()))
        if not torch.is_grad_enabled() and self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        K = self.kernel(T)
        value = (K, toeplitz_weight(K) if mode == "toeplitz" else None)
        self._cache = (key, value) if not torch.is_grad_enabled() else None
        return value


def toeplitz_weight(K: torch.Tensor) -> torch.Tensor:
    """``W[i T + s, o T + t] = K[o, i, t - s]`` for ``t >= s``, else 0: shape (Ni T, No T)."""
    No, Ni, T = K.shape
    windows = F.pad(K, (T - 1, 0)).unfold(-1, T, 1)  # (No, Ni, T_j, T_t): [j, t] = K[j + t - (T - 1)]
    W = windows.flip(-2)  # (No, Ni, T_s, T_t): [s, t] = K[t - s], zero for t < s
    return W.permute(1, 2, 0, 3).reshape(Ni * T, No * T)


def toeplitz_conv(x: torch.Tensor, K: torch.Tensor, W: torch.Tensor | None = None) -> torch.Tensor:
    """Causal multi-channel convolution as one GEMM: ``y[b, t, o] = sum_{i, s <= t} K[o, i, t - s] x[b, s, i]``."""
    B, T, Ni = x.shape
    No = K.shape[0]
    W = toeplitz_weight(K) if W is None else W  # (Ni T, No T)
    y = x.transpose(1, 2).reshape(B, Ni * T) @ W  # (B, No T)
    return y.view(B, No, T).transpose(1, 2)  # (B, T, No)


def fft_conv(x: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """The same causal convolution through a zero-padded FFT of length 2T."""
    T = x.shape[1]
    Xf = torch.fft.rfft(x.transpose(1, 2), n=2 * T)  # (B, Ni, T + 1)
    Kf = torch.fft.rfft(K, n=2 * T)  # (No, Ni, T + 1)
    Yf = torch.einsum("bif,oif->bof", Xf, Kf)  # (B, No, T + 1)
    return torch.fft.irfft(Yf, n=2 * T)[..., :T].transpose(1, 2)  # (B, T, No)


def ssm_recurrence_ref(
    x: torch.Tensor, A_bar: torch.Tensor, B_bar: torch.Tensor, C: torch.Tensor, D: torch.Tensor
) -> torch.Tensor:
    """Reference: Eq. 6 stepped in a loop with the dense block matrices.

    ``H_k = A_bar' H_{k-1} + B_bar' x_k``, ``y_k = 2 Re(C' H_k) + D' x_k`` with ``A_bar'`` (Nc Hc x Nc Hc)
    block-diagonal, ``B_bar'`` (Nc Hc x Nc), ``C'`` (Nc x Nc Hc) and ``D'`` (Nc x Nc). ``x``: (B, T, Nc).
    """
    Bsz, T, Nc = x.shape
    Hc = A_bar.shape[1]
    A_big = torch.diag_embed(A_bar.reshape(-1))  # (Nc Hc, Nc Hc), block-diagonal (diagonal blocks)
    B_big = torch.zeros(Nc * Hc, Nc, dtype=B_bar.dtype, device=x.device)  # (Nc Hc, Nc)
    for i in range(Nc):
        B_big[i * Hc : (i + 1) * Hc, i] = B_bar[i]
    C_big = C.reshape(C.shape[0], Nc * Hc)  # (Nc_out, Nc Hc)
    H = torch.zeros(Bsz, Nc * Hc, dtype=A_bar.dtype, device=x.device)  # (B, Nc Hc)
    xc = x.to(A_bar.dtype)
    ys = []
    for k in range(T):
        H = H @ A_big.T + xc[:, k] @ B_big.T  # (B, Nc Hc)
        ys.append(2.0 * (H @ C_big.T).real + x[:, k] @ D.T)  # (B, Nc_out)
    return torch.stack(ys, 1)  # (B, T, Nc_out)


class S4Block(nn.Module):
    """One S4 block: pre-norm, the Eq. 6 SSM, GELU, the channel-mixing linear map, residual."""

    def __init__(self, n_channels: int, cfg: S4Config, dropout: float, generator: torch.Generator) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(n_channels)
        self.ssm = S4DKernel(n_channels, cfg, generator)
        self.mix = nn.Linear(n_channels, n_channels)
        self.dropout = nn.Dropout(dropout)

    def forward(self, u: torch.Tensor, mode: str | None = None) -> torch.Tensor:
        y = self.ssm(self.norm(u), mode)  # (B, T, Nc)
        return u + self.dropout(self.mix(F.gelu(y)))  # (B, T, Nc)


class S4Stack(nn.Module):
    """The N S4 blocks of the S4 module over ``x_trj`` (B, T, J) -> ``h_s4`` per step (B, T, N_c)."""

    def __init__(self, J: int, cfg: S4Config, dropout: float, generator: torch.Generator) -> None:
        super().__init__()
        self.n_channels = cfg.d_channels or J
        self.in_proj = nn.Linear(J, self.n_channels) if cfg.d_channels else nn.Identity()
        self.blocks = nn.ModuleList(S4Block(self.n_channels, cfg, dropout, generator) for _ in range(cfg.n_blocks))
        self.norm = nn.LayerNorm(self.n_channels)

    def forward(self, x_trj: torch.Tensor, mode: str | None = None) -> torch.Tensor:
        h = self.in_proj(x_trj)  # (B, T, N_c)
        for block in self.blocks:
            h = block(h, mode)  # (B, T, N_c)
        return self.norm(h)  # (B, T, N_c)
