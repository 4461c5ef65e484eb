"""Scoring latency of the PMAP scorer for N candidates of T = 64, and its FLOP rate vs the machine's GEMM rate.

Timed: ``PMAPModel.score_candidates`` (MTF + TCI for N candidates against a prepared context), i.e.
excluding feature extraction as the paper does; the context preparation from encoder features
(projections, keys/values over the 196 image and 12 text tokens), done once per decision, is timed
separately. FLOPs are counted with ``torch.utils.flop_counter`` (matmuls and attention), and the
machine's rate is a 1024^3 float32 ``torch.mm`` measured in the same run. Random weights: latency does not
depend on their values.
"""

from __future__ import annotations

import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from reranker.scorer.config import ScorerConfig, load_config
from reranker.scorer.model import FeatureSpec, PMAPModel

NS = (1, 16, 64)
T = 64
TEXT_TOKENS = 12
MINILM_DIM = 384
PAPER_MS_PER_SAMPLE = 0.34  # RTX 4090, excluding feature extraction


NOTES = [
    "## Notes", "",
    "- The candidates' branch is batched: MTF and TCI run as GEMMs over the N x S trajectory tokens, against image and "
    "text keys/values (and the text queries' self-attention) computed once per decision; at inference the S4 kernel "
    "and its Toeplitz matrix are cached, so S4 costs one (N, 8 T) x (8 T, 8 T) GEMM per block.",
    "- N = 1 is memory-bound (every weight of the per-candidate path is read for 4 tokens), so the cost per candidate "
    "falls with N until the GEMMs run near the measured rate.",
    "- The 0.34 ms goal (the paper's RTX 4090 figure) needs the GFLOP/s stated above: the default config (d' = 512) "
    "cannot reach it on this 2-core CPU by arithmetic alone, whatever the implementation; the slim config comes "
    "within about 2x of it on one core.",
    "- Two-thread rows are only meaningful at load ~0; on a shared machine the one-thread rows are the reliable ones.",
    "",
]


def _times_ms(fn, repeats: int, warmup: int = 5) -> tuple[float, float]:
    """(median, min) wall time [ms] over ``repeats`` calls after ``warmup``."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times), 1e3 * min(times)


def _median_ms(fn, repeats: int, warmup: int = 5) -> float:
    return _times_ms(fn, repeats, warmup)[0]


def matmul_rate(n: int = 1024, repeats: int = 20) -> float:
    """Measured float32 GEMM rate [GFLOP/s] of an n x n x n ``torch.mm``."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    ms = _median_ms(lambda: a @ b, repeats)
    return 2 * n**3 / (ms * 1e-3) / 1e9


def _flops(fn) -> int:
    with FlopCounterMode(display=False) as fc:
        fn()
    return fc.get_total_flops()


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        return platform.processor() or "unknown"


def bench_config(cfg: ScorerConfig, repeats: int) -> list[dict[str, float]]:
    cfg.model.dropout = 0.0
    H, W = cfg.encoders.image_size
    k = len(cfg.encoders.cnn_channels)
    spec = FeatureSpec(MINILM_DIM, cfg.encoders.cnn_channels[-1], (H >> k) * (W >> k), "bench", "bench")
    model = PMAPModel(cfg, spec, seed=0).eval()
    g = torch.Generator().manual_seed(0)
    feats = torch.randn(1, spec.n_image_tokens, spec.image_dim, generator=g)  # (1, P, D_img)
    txt = torch.randn(1, TEXT_TOKENS, MINILM_DIM, generator=g)  # (1, S, D_txt)
    txt_mask = torch.ones(1, TEXT_TOKENS, dtype=torch.bool)
    rows = []
    with torch.inference_mode():
        ctx_ms = _median_ms(lambda: model.context_from_features(feats, txt, txt_mask), repeats)
        ctx = model.context_from_features(feats, txt, txt_mask)
        if model.glimpse is not None:  # the glimpses crop a full-resolution image (a random one here)
            Hs, Ws = cfg.model.glimpse.source_size
            ctx.glimpse_source = model.glimpse.prepare(torch.randint(0, 256, (1, Hs, Ws, 3), generator=g,
                                                                     dtype=torch.uint8))
        for N in NS:
            x = torch.randn(N, T, 8, generator=g)  # (N, T, J)
            lengths = torch.full((N,), T)
            fn = lambda x=x, lengths=lengths: model.score_candidates(ctx, x, lengths)  # noqa: E731
            ms, ms_min = _times_ms(fn, repeats)
            flops = _flops(fn)
            rows.append({"N": N, "ms": ms, "ms_min": ms_min, "ms_per_cand": ms / N, "gflop": flops / 1e9,
                         "gflops": flops / (ms * 1e-3) / 1e9, "ctx_ms": ctx_ms})
    return rows


def main(out: str | Path = "outputs/benchmarks/scorer.md", config: str | None = None, repeats: int = 30,
         threads: tuple[int, ...] = (1, 2)) -> int:
    configs = [config] if config else ["configs/scorer/default.yaml", "configs/scorer/slim.yaml"]  # shipped
    n_threads = torch.get_num_threads()
    load = os.getloadavg()[0]
    lines = [
        "# PMAP scorer latency (CPU)", "",
        f"Command: `{' '.join(['python', *sys.argv])}`  ",
        f"Machine: {cpu_name()}, {os.cpu_count()} cores; torch {torch.__version__}, float32, eager, "
        "`torch.inference_mode`  ",
        f"Trajectories T = {T}, J = 8; context: {TEXT_TOKENS} text tokens and 196 image tokens; feature extraction "
        "(MiniLM, CNN) excluded as in the paper (0.34 ms per sample on an RTX 4090). Times are medians (and minima) "
        f"of {repeats} calls; the GEMM rate (1024^3 `torch.mm`) is measured in the same run with the same threads.  ",
        f"1-minute load average when the run started: {load:.2f} (the machine is shared: a load above 0 means other "
        "processes competed for the cores, which hurts 2-thread OpenMP runs most).", "",
    ]
    try:
        for nt in threads:
            torch.set_num_threads(nt)
            rate = matmul_rate()
            lines += [f"## {nt} thread(s): measured GEMM rate **{rate:.1f} GFLOP/s**", ""]
            for path in configs:
                lines += _config_section(path, bench_config(load_config(path), repeats), rate)
    finally:
        torch.set_num_threads(n_threads)
    lines += NOTES
    text = "\n".join(lines) + "\n"
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(text)
    print(text)
    return 0


def _config_section(path: str, rows: list[dict[str, float]], rate: float) -> list[str]:
    m = load_config(path).model
    name = path
    lines = [
        f"### `{name}`: d' = {m.d_model}, d_ff = {m.d_ff}, heads = {m.n_heads}, L = {m.mtf.segment_length}, "
        f"N = {m.mtf.s4.n_blocks} S4 blocks, M = {m.mtf.n_layers} layers", "",
        f"Context preparation (once per decision, from encoder features): {rows[0]['ctx_ms']:.2f} ms", "",
        "| N candidates | per call [ms] (min) | per candidate [ms] | GFLOP per call | achieved GFLOP/s | % of GEMM "
        "rate |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| {r['N']} | {r['ms']:.2f} ({r['ms_min']:.2f}) | {r['ms_per_cand']:.3f} | {r['gflop']:.3f} | "
                     f"{r['gflops']:.1f} | {100 * r['gflops'] / rate:.0f}% |")
    r64 = rows[-1]
    verdict = "meets" if r64["ms_per_cand"] < PAPER_MS_PER_SAMPLE else "misses"
    need = r64["gflop"] / 64 / (PAPER_MS_PER_SAMPLE * 1e-3)  # GFLOP/s needed for the goal
    lines += ["", f"At N = 64: {r64['ms_per_cand']:.3f} ms per candidate, {verdict} the 0.34 ms goal "
              f"({r64['gflop'] / 64 * 1e3:.0f} MFLOP per candidate; at the measured GEMM rate the floor is "
              f"{r64['gflop'] / 64 / rate * 1e3:.3f} ms; the goal needs {need:.0f} GFLOP/s, "
              f"{need / rate:.1f}x the measured rate).", ""]
    return lines
