"""What a scorer checkpoint uses: accuracy with images or instructions shuffled across samples, mean
p(aligned), accuracy and share of the errors per candidate family, and within-scene ranking; with
``--decompose``, per family the mean logit difference (aligned - not) of the main path (Eq. 10 without the gates),
of the attribute gate and of the intent gate, which add up to the scorer's.

    .venv/bin/python benchmarks/diagnose_scorer.py [--checkpoint reranker/checkpoints/default]
        [--data data/pmap_sim --split val --seed 0]

A scorer that ignores the image keeps its accuracy when the images are shuffled; one that reads the
instruction loses accuracy when the instructions are.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np


def main() -> None:
    from reranker.dataset.pmap import load_split
    from reranker.scorer.evaluate import within_scene_ranking
    from reranker.scorer.model import PMAPScorer

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="reranker/checkpoints/default")
    ap.add_argument("--data", default="data/pmap_sim")
    ap.add_argument("--split", default="val")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--decompose", action="store_true", help="per family, the logit difference of each path")
    args = ap.parse_args()
    sc = PMAPScorer.from_checkpoint(args.checkpoint)
    ds = load_split(args.split, tuple(sc.image_size), args.data)
    samples = [ds[i] for i in range(len(ds))]
    y = np.array([s.label for s in samples])
    perm = np.random.default_rng(args.seed).permutation(len(samples))

    def scores(image_of, text_of) -> np.ndarray:
        return np.array([float(sc.score(image_of(i), text_of(i), [s.trajectory])[0]) for i, s in enumerate(samples)])

    p = scores(lambda i: samples[i].image, lambda i: samples[i].instruction)
    p_img = scores(lambda i: samples[perm[i]].image, lambda i: samples[i].instruction)
    p_txt = scores(lambda i: samples[i].image, lambda i: samples[perm[i]].instruction)
    acc = lambda q: float(((q >= 0.5) == y).mean())  # noqa: E731
    print(f"{args.checkpoint} on {args.data}/{args.split} ({len(samples)} samples)")
    print(f"accuracy {acc(p):.3f}; images shuffled {acc(p_img):.3f} (mean |dp| {np.abs(p_img - p).mean():.3f}); "
          f"instructions shuffled {acc(p_txt):.3f} (mean |dp| {np.abs(p_txt - p).mean():.3f})")
    ws = within_scene_ranking(y, p, [s.metadata for s in samples])
    print(f"within-scene pairwise accuracy {ws['pairwise_accuracy']:.3f} over {ws['pairs']} pairs in {ws['scenes']} "
          "scenes")
    fam = defaultdict(list)
    for s, q in zip(samples, p, strict=True):
        fam[s.metadata.get("candidate_family", "?")].append((s.label, q))
    print("| candidate family | n | success rate | mean p(aligned) | accuracy | share of the errors |\n"
          "|---|---|---|---|---|---|")
    n_err = max(int(((p >= 0.5) != y).sum()), 1)
    for f, v in sorted(fam.items()):
        a = np.array(v)
        wrong = int(((a[:, 1] >= 0.5) != a[:, 0]).sum())
        print(f"| {f} | {len(a)} | {a[:, 0].mean():.2f} | {a[:, 1].mean():.3f} | {1 - wrong / len(a):.3f} | "
              f"{wrong / n_err:.2f} |")
    if args.decompose:
        decompose(sc, samples)


def decompose(sc, samples) -> None:
    """Per candidate family, the mean logit difference of the main path, the attribute gate and the intent gate."""
    import torch

    from reranker.scorer.data import pad_trajectories

    m = sc.model
    A = m.attributes
    rows = defaultdict(list)
    with torch.no_grad():
        for s in samples:
            ctx = sc.context(s.image, s.instruction)
            x, L = pad_trajectories([s.trajectory])
            h, mask, gl = m.trajectory_tokens(ctx, x, L)
            parts = [m.tci(ctx, h, mask)]
            if A is not None:
                h_g, vis, _, win = gl
                g_col, g_cat = A.keyframe_heads(h_g, win)
                (t_col, t_cat), _ = ctx.text_attributes
                parts.append(A.gate(A.keyframe_agreement(g_col, g_cat, t_col, t_cat, vis[:, A.k])))
                if A.intent is not None:
                    parts.append(A.intent.gate(m._intent(ctx, h, mask, gl)[0]))
            rows[s.metadata.get("candidate_family", "?")].append([float(z[0, 1] - z[0, 0]) for z in parts])
    names = ["main path", "attribute gate", "intent gate"][: len(next(iter(rows.values())))]
    print("\n| candidate family | n | " + " | ".join(names) + " |\n|---|---|" + "---|" * len(names))
    for f, v in sorted(rows.items()):
        a = np.array(v).mean(0)
        print(f"| {f} | {len(v)} | " + " | ".join(f"{x:+.2f}" for x in a) + " |")



if __name__ == "__main__":
    main()
