"""The glimpse colour heads on their own: a CNN and a per-pixel head trained alone on the training split's glimpse
windows, and the heads inside trained checkpoints, on the validation and held-out-object splits' grasp windows.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/probe_colour_heads.py \
        [--checkpoints reranker/checkpoints/default ...] [--train-samples 6000] [--steps 1500] [--seed 0]
        [--targets nearest|footprint]

Windows: every visible glimpse (grasp, release, end) of ``--train-samples`` training samples (drawn with ``--seed``)
with the targets the scorer trains its heads on (``attribute_targets`` under ``--targets``, the rule of
``attributes.glimpse_targets``: "nearest", the colour of the object whose centre projects nearest the glimpse
centre, within half a window, else "none"; "footprint", the object whose footprint holds the centre, "none"
where no object reaches into the window, the windows in between left out); evaluation on the grasp glimpse of 1,000
validation and 500 held-out-object samples. The standalone heads use the scorer's own weight init
(``init_weights``), Adam at 3e-4 with a cosine decay, batches of 192 windows. Prints accuracy per true colour.
"""

from __future__ import annotations

import argparse
import math
import time
from collections import defaultdict
from dataclasses import replace

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


def main(argv: list[str] | None = None) -> int:
    from reranker.dataset.pmap import load_split
    from reranker.scorer.attributes import SHAPE_CHANNELS, PixelColour, _small_cnn, attribute_targets
    from reranker.scorer.config import GLIMPSE_TARGETS, load_config
    from reranker.scorer.data import collate
    from reranker.scorer.glimpse import GlimpseEncoder
    from reranker.scorer.model import PMAPScorer, init_weights

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/scorer/shipped.yaml", help="for the glimpse geometry and vocabulary")
    ap.add_argument("--root", default="data/pmap_sim")
    ap.add_argument("--checkpoints", nargs="*", default=["reranker/checkpoints/default"])
    ap.add_argument("--train-samples", type=int, default=6000)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--targets", choices=GLIMPSE_TARGETS, default="nearest",
                    help="the labelling rule of the windows (attributes.glimpse_targets), for training and evaluation")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_config(args.config)
    G, A = GlimpseEncoder(cfg.model.glimpse, 8), replace(cfg.model.attributes, glimpse_targets=args.targets)
    k = cfg.model.glimpse.keyframes.index(A.keyframe)
    names = (*A.colours, "none")

    def windows(split: str, n: int, seed: int, grasp_only: bool):
        ds = load_split(split, cfg.input_image_size, args.root)
        idx = np.random.default_rng(seed).choice(len(ds), min(n, len(ds)), replace=False)
        W, Y = [], []
        for s in range(0, len(idx), 64):
            b = collate([ds[int(i)] for i in idx[s:s + 64]], cfg.input_image_size)
            with torch.no_grad():
                uv, front = G.camera(G.points(b.trajectories, b.lengths), G.aspect)
                vis = front & (uv >= 0).all(-1) & (uv < 1).all(-1)
                w = G.windows(G.prepare(b.images), torch.where(vis[..., None], uv, torch.full_like(uv, 0.5)))
            gc = attribute_targets(b.metadata, uv, A, cfg.model.glimpse)[0]
            counts["visible"] += int(vis.sum()) if not grasp_only else 0
            counts["ignored"] += int((vis & (gc < 0)).sum()) if not grasp_only else 0
            counts["none"] += int((vis & (gc == len(A.colours))).sum()) if not grasp_only else 0
            keep = vis & (gc >= 0)
            if grasp_only:
                keep[:, [j for j in range(keep.shape[1]) if j != k]] = False
            W.append(w[keep])
            Y.append(gc[keep])
        return torch.cat(W), torch.cat(Y)

    counts: dict[str, int] = defaultdict(int)  # the training windows under --targets
    t0 = time.perf_counter()
    train = windows("train", args.train_samples, args.seed, grasp_only=False)
    evals = {"val": windows("val", 1000, args.seed + 1, True),
             "test_unseen_objects": windows("test_unseen_objects", 500, args.seed + 2, True)}
    print(f"windows: train {len(train[1])}, " + ", ".join(f"{s} {len(v[1])}" for s, v in evals.items())
          + f" ({time.perf_counter() - t0:.0f} s); of the {counts['visible']} visible training windows "
          f"{counts['none']} are none and {counts['ignored']} ignored ({args.targets} targets)", flush=True)

    def report(label: str, predict) -> None:
        for split, (W, Y) in evals.items():
            with torch.no_grad():
                P = predict(W)
            per = defaultdict(list)
            for y, p in zip(Y.tolist(), P.tolist(), strict=True):
                per[names[y]].append(y == p)
            cols = ", ".join(f"{c} {100 * np.mean(v):.0f}% ({len(v)})" for c, v in sorted(per.items()))
            print(f"| {label} | {split} | {100 * (P == Y).float().mean():.1f}% | {cols} |", flush=True)

    class CNNHead(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net, self.out = _small_cnn(3), nn.Linear(SHAPE_CHANNELS[-1], len(names))

        def forward(self, w):
            return self.out(self.net(w).mean((2, 3)))

    print("| head | split | accuracy | per true colour (windows) |\n|---|---|---|---|")
    for label, make in (("CNN, trained alone", CNNHead),
                        ("per pixel, trained alone", lambda: PixelColour(len(names), cfg.model.glimpse.patch_px))):
        torch.manual_seed(args.seed)
        head = make()
        init_weights(head, torch.Generator().manual_seed(args.seed))
        opt = torch.optim.Adam(head.parameters(), 3e-4)
        g = torch.Generator().manual_seed(args.seed)
        for step in range(args.steps):
            for group in opt.param_groups:
                group["lr"] = 3e-4 * min(1.0, (step + 1) / 50) * 0.5 * (1 + math.cos(math.pi * step / args.steps))
            i = torch.randint(len(train[1]), (192,), generator=g)
            loss = F.cross_entropy(head(train[0][i]), train[1][i])
            opt.zero_grad()
            loss.backward()
            opt.step()
        report(label, lambda W, h=head: h(W).argmax(-1))
    for ck in args.checkpoints:
        heads = PMAPScorer.from_checkpoint(ck, backend="eager").model.attributes
        if heads is None or not heads.colour_from_windows:
            print(f"{ck}: no colour head that reads the windows alone")
            continue
        report(f"`{ck}`", lambda W, h=heads: h.glimpse_heads(torch.zeros(len(W), 1, 1), W[:, None])[0][:, 0].argmax(-1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
