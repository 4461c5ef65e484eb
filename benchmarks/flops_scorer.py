"""Where a scorer's arithmetic goes: MFLOP per candidate of ``score_candidates`` (the inference graph) by module,
counted by ``torch.utils.flop_counter`` (matmuls, convolutions, attention) at N candidates of T waypoints.

    .venv/bin/python benchmarks/flops_scorer.py [--checkpoint reranker/checkpoints/default] [--n 64] [--t 64]
        [--depth 2]

The image and the candidates are random (``--seed``): the count depends on the shapes only.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode


def main(argv: list[str] | None = None) -> int:
    from reranker.scorer.data import pad_trajectories
    from reranker.scorer.model import PMAPScorer

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="reranker/checkpoints/default")
    ap.add_argument("--n", type=int, default=64, help="candidates")
    ap.add_argument("--t", type=int, default=64, help="waypoints per candidate")
    ap.add_argument("--depth", type=int, default=2, help="module depth of the breakdown (1: the top modules)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_grad_enabled(False)
    sc = PMAPScorer.from_checkpoint(args.checkpoint, backend="eager")
    rng = np.random.default_rng(args.seed)
    image = rng.integers(0, 256, (*sc.image_size, 3), dtype=np.uint8)
    ctx = sc.context(image, "put the coke can in the bowl")
    closed = (np.arange(args.t)[:, None] >= args.t // 2).astype(np.float64)  # closes half-way
    cands = [np.concatenate([rng.normal(size=(args.t, 7)) * 0.05 + [0.5, 0, 0.2, 1, 0, 0, 0], closed], 1)
             for _ in range(args.n)]
    x, lengths = pad_trajectories(cands)
    counter = FlopCounterMode(display=False, depth=args.depth)
    with counter:
        sc.model.score_candidates(ctx, x, lengths)
    print(f"`{args.checkpoint}`, N = {args.n}, T = {args.t}: {counter.get_total_flops() / args.n / 1e6:.2f} MFLOP "
          "per candidate\n\n| module | MFLOP per candidate |\n|---|---|")
    rows = sorted(counter.get_flop_counts().items(), key=lambda kv: -sum(kv[1].values()))
    for name, ops in rows:
        if name != "Global" and name.count(".") < args.depth:
            print(f"| {name} | {sum(ops.values()) / args.n / 1e6:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
