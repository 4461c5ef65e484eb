"""Where grounding fails: the scorer's main path and its attribute heads apart, on the grounding benchmark's scenes.

    .venv/bin/python benchmarks/diagnose_grounding.py [--checkpoint reranker/checkpoints/default]

Per split (``seen``, ``unseen_objects``; the scenes cached by ``bench_grounding.py --scenes 200``), top-1 of:
``main`` (Eq. 10's logits alone, without the attribute gate), ``agree`` (the gate's share alone), ``full`` (the
two, as the scorer ranks); and the heads' accuracy: ``tcol`` (the text heads' target colour, over the
instructions whose words, as the lexicon writes them, say the target's colour), ``tcat`` (target category),
``gcol`` / ``gcat`` (the grasp glimpse's colour and category, per candidate, against the object it was planned
for). The text colours predicted are counted too.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_grounding as bg  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    from envs.tabletop.catalogue import get_object
    from reranker.scorer.data import pad_trajectories, resize_image
    from reranker.scorer.lexicon import apply_lexicon
    from reranker.scorer.model import PMAPScorer

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="reranker/checkpoints/default")
    ap.add_argument("--cache", type=Path, default=Path("data/grounding"))
    ap.add_argument("--scenes", type=int, default=200)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    torch.set_grad_enabled(False)
    sc = PMAPScorer.from_checkpoint(args.checkpoint, backend="eager")
    m, A = sc.model, sc.model.attributes
    if A is None:
        raise SystemExit("the checkpoint has no attribute heads")
    cfg = m.cfg.model.attributes
    for i, split in enumerate(("seen", "unseen_templates", "unseen_objects")):
        path = args.cache / f"{split}_s{bg.DEFAULT_SEED + i * 1_000_000}_n{args.scenes}"
        if not path.with_suffix(".npz").is_file():
            raise SystemExit(f"{path}.npz missing: run benchmarks/bench_grounding.py --scenes {args.scenes} first")
        res: dict[str, list] = {k: [] for k in ("main", "agree", "full", "tcol", "tcat", "gcol", "gcat")}
        said = Counter()
        family: dict[str, dict[str, list]] = {}
        for s in bg.load_split(path)["scenes"]:
            ctx = sc.context(resize_image(s["image"], tuple(sc.image_size)), s["instruction"])
            x, L = pad_trajectories(s["candidates"])
            h, mask, (h_g, vis, _, win) = m.trajectory_tokens(ctx, x, L)
            main = m.tci(ctx, h, mask)
            g_col, g_cat = A.keyframe_heads(h_g, win)
            (t_col, t_cat), _ = ctx.text_attributes
            gate = A.gate(A.keyframe_agreement(g_col, g_cat, t_col, t_cat, vis[:, A.k]))
            md, gd = (main[:, 1] - main[:, 0]).numpy(), (gate[:, 1] - gate[:, 0]).numpy()
            c = s["correct"]
            res["main"].append(np.argmax(md) == c)
            res["agree"].append(np.argmax(gd) == c)
            res["full"].append(np.argmax(md + gd) == c)
            fam = family.setdefault(s["family"], {"main": [], "agree": [], "full": []})
            for k in fam:
                fam[k].append(res[k][-1])
            target = get_object(s["objects"][c])
            if target.colour in apply_lexicon(s["instruction"], sc.lexicon).split():
                named = cfg.colours[int(t_col.argmax())]
                res["tcol"].append(named == target.colour)
                said[named] += 1
            res["tcat"].append(cfg.categories[int(t_cat.argmax())] == target.category.value)
            for j, name in enumerate(s["objects"]):
                o = get_object(name)
                res["gcol"].append((*cfg.colours, "none")[int(g_col[j].argmax())] == o.colour)
                res["gcat"].append((*cfg.categories, "none")[int(g_cat[j].argmax())] == o.category.value)
        figures = ", ".join(f"{k} {100 * np.mean(v):.1f}% (n = {len(v)})" for k, v in res.items())
        print(f"{split}: {figures}; text colours named: {dict(said)}")
        print(f"  {split} by family: " + "; ".join(
            f"{f} (n = {len(d['full'])}): " + ", ".join(f"{k} {100 * np.mean(v):.0f}%" for k, v in d.items())
            for f, d in sorted(family.items())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
