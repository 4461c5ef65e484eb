"""S4D: the convolution kernel (Eqs. 4-5) against the recurrence (Eqs. 3, 6) and the ZOH closed form."""

from __future__ import annotations

import pytest
import torch

from reranker.scorer.config import S4Config
from reranker.scorer.s4 import S4DKernel, S4Stack, fft_conv, ssm_recurrence_ref, toeplitz_conv


def _random_kernel(n_channels: int, d_state: int, init: str, seed: int) -> S4DKernel:
    g = torch.Generator().manual_seed(seed)
    k = S4DKernel(n_channels, S4Config(d_state=d_state, init=init), g)
    with torch.no_grad():  # random parameters, not only the initialisation
        k.log_dt.uniform_(-5.0, -1.0, generator=g)
        k.log_A_real.normal_(-0.5, 0.5, generator=g)
        k.A_imag.normal_(0.0, 3.0, generator=g)
        k.B.normal_(0.0, 1.0, generator=g)
        k.C.normal_(0.0, 0.5, generator=g)
        k.D.normal_(0.0, 0.5, generator=g)
    return k


@pytest.mark.parametrize("init", ["s4d-lin", "s4d-inv"])
@pytest.mark.parametrize("mode", ["toeplitz", "fft"])
def test_convolution_equals_recurrence(init: str, mode: str) -> None:
    k = _random_kernel(n_channels=8, d_state=16, init=init, seed=1)
    x = torch.randn(3, 50, 8, generator=torch.Generator().manual_seed(2))  # (B, T, J)
    with torch.no_grad():
        y_conv = k(x, mode)
        y_rec = k(x, "recurrent")
    scale = y_rec.abs().max()
    assert y_conv.shape == y_rec.shape == (3, 50, 8)
    assert torch.allclose(y_conv, y_rec, atol=2e-5 * scale, rtol=1e-4), (y_conv - y_rec).abs().max() / scale


def test_kernel_matches_dense_zoh_closed_form() -> None:
    """For a diagonal A: K_k = C exp(dt A)^k (dt A)^-1 (exp(dt A) - I) dt B with dense matrix functions."""
    k = _random_kernel(n_channels=2, d_state=8, init="s4d-lin", seed=3)
    T = 24
    with torch.no_grad():
        K = k.kernel(T).double()  # (2, 2, T)
        dt = torch.exp(k.log_dt).double()
        A = torch.complex(-torch.exp(k.log_A_real), k.A_imag).to(torch.complex128)
        B = torch.view_as_complex(k.B).to(torch.complex128)
        C = torch.view_as_complex(k.C).to(torch.complex128)
        for i in range(2):
            dA = torch.diag(dt[i] * A[i])  # (Hc, Hc) dense
            A_bar = torch.linalg.matrix_exp(dA)
            B_bar = torch.linalg.solve(dA, (A_bar - torch.eye(len(dA), dtype=dA.dtype)) @ (dt[i] * B[i]))
            for o in range(2):
                ref = torch.stack([2 * (C[o, i] @ torch.linalg.matrix_power(A_bar, s) @ B_bar).real for s in range(T)])
                assert torch.allclose(K[o, i], ref, rtol=1e-4, atol=1e-5 * ref.abs().max())


def test_toeplitz_and_fft_agree_on_long_sequences() -> None:
    g = torch.Generator().manual_seed(4)
    x, K = torch.randn(2, 300, 3, generator=g), torch.randn(3, 3, 300, generator=g) * 0.1
    assert torch.allclose(toeplitz_conv(x, K), fft_conv(x, K), atol=1e-4)


def test_recurrence_is_eq6_block_structure() -> None:
    """One channel, one mode: the recurrence is h_k = a h_{k-1} + b x_k, y_k = 2 Re(c h_k) + d x_k."""
    a, b = torch.tensor([[0.9 + 0.1j]]), torch.tensor([[0.5 + 0.0j]])
    c, d = torch.tensor([[[1.0 - 0.5j]]]), torch.tensor([[0.3]])
    x = torch.tensor([[[1.0], [0.0], [2.0]]])
    y = ssm_recurrence_ref(x, a, b, c, d)[0, :, 0]
    h, ref = 0j, []
    for xk in (1.0, 0.0, 2.0):
        h = complex(a) * h + complex(b) * xk
        ref.append(2 * (complex(c.flatten()[0]) * h).real + 0.3 * xk)
    assert torch.allclose(y, torch.tensor(ref), atol=1e-6)


def test_stack_conv_equals_recurrent_and_is_causal() -> None:
    g = torch.Generator().manual_seed(5)
    stack = S4Stack(8, S4Config(n_blocks=3, d_state=8), dropout=0.0, generator=g).eval()
    x = torch.randn(2, 20, 8, generator=g)
    with torch.no_grad():
        y = stack(x)
        assert torch.allclose(y, stack(x, "recurrent"), atol=1e-4)
        x2 = x.clone()
        x2[:, 15:] = 100.0  # the future does not change the past
        assert torch.allclose(stack(x2)[:, :15], y[:, :15], atol=1e-5)


def test_toeplitz_weight_matches_definition() -> None:
    from reranker.scorer.s4 import toeplitz_weight

    K = torch.randn(2, 3, 5, generator=torch.Generator().manual_seed(6))
    W = toeplitz_weight(K).view(3, 5, 2, 5)  # (i, s, o, t)
    for i, s, o, t in [(0, 0, 0, 0), (1, 2, 1, 4), (2, 4, 0, 1), (2, 1, 1, 3)]:
        assert W[i, s, o, t] == (K[o, i, t - s] if t >= s else 0.0)


def test_inference_cache_follows_parameter_updates() -> None:
    k = _random_kernel(n_channels=4, d_state=8, init="s4d-lin", seed=7)
    x = torch.randn(2, 16, 4, generator=torch.Generator().manual_seed(8))
    with torch.no_grad():
        y1 = k(x, "toeplitz")
        k.C.mul_(2.0)  # an in-place update (as an optimiser step or load_state_dict does)
        y2 = k(x, "toeplitz")
        assert torch.allclose(y2, k(x, "recurrent"), atol=1e-4) and not torch.allclose(y1, y2)
