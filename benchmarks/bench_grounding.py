"""Grounding benchmark: does the PMAP scorer pick the object the instruction names?

Per scene, one candidate per object the instruction's verb can act on (every graspable object for the pick
families, every pushable one for push; never the receptacle or reference), each the scripted expert's plan
for the instruction retargeted to that object, executed in physics from the same start: exactly one candidate
accomplishes the instruction (scenes where that is not so, about 3 in 100, are dropped and counted). At
least half of the scenes hold a same-category distractor (a second can, block or fruit: ``same``), the rest
only other-category ones (``other``). The scorer alone (no feasibility filter, no consensus term) ranks the
candidates:

- top-1 pick accuracy (chance: the mean of 1/k over scenes with k candidates);
- pairwise accuracy of the aligned candidate against each wrong one (ties 1/2), split by whether the wrong
  one's object shares the target's category;
- the same with the images shuffled across the split's scenes and with a blank (grey) image, which a scorer
  that reads the image cannot survive.

Three splits: ``seen`` (templates of group A, objects of the training catalogue), ``unseen_templates``
(group B templates), ``unseen_objects`` (the target is a held-out object: 7up can, blue block). Scene seeds
start at ``--seed`` (default 5,000,000: disjoint from the datasets' SeedSequence-derived seeds, the studies'
0-99 and the tuning seeds 2,000,000+). The simulated scenes are cached in ``--cache`` (npz + JSON, no
pickle), so another checkpoint is scored without simulating again. Every figure carries its count and a
Wilson 95% interval.

    .venv/bin/python benchmarks/bench_grounding.py [--checkpoint reranker/checkpoints/default] [--scenes 200]
        [--out benchmarks/results/grounding.md]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

SPLITS = {"seen": ("A",), "unseen_templates": ("B",), "unseen_objects": ("A",)}
HELDOUT_OBJECTS = ("7up can", "blue block")  # configs/dataset/default.yaml
PUSHABLE = ("block", "can")
DEFAULT_SEED = 5_000_000


def wilson(k: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a proportion k / n."""
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return float(c - h), float(c + h)


def alternatives(env) -> list[int]:
    """Indices of the objects the instruction's verb can act on: the candidates' targets."""
    task = env.current_task
    ok = [k for k, o in enumerate(env.objects) if k != task.reference and o.spec.graspable]
    if task.family == "push":
        ok = [k for k in ok if env.objects[k].spec.category.value in PUSHABLE]
    return ok


def build_split(split: str, n_scenes: int, seed: int, log=print) -> dict:
    """Simulate ``n_scenes`` accepted scenes of ``split``: images, instructions, candidates and labels."""
    import gymnasium as gym

    import envs  # noqa: F401
    from policies.failure_modes import plan_surrogate
    from policies.scripted_expert import ScriptedExpert
    from reranker.executor import Executor

    seen = tuple(o for o in _catalogue() if o not in HELDOUT_OBJECTS)
    objects = None if split == "unseen_objects" else seen
    env = gym.make("TabletopPanda-v0", template_groups=SPLITS[split], objects=objects,
                   same_category_share=0.6).unwrapped
    expert, executor = ScriptedExpert(), Executor("panda")
    want = {"same": n_scenes - n_scenes // 2, "other": n_scenes // 2}
    scenes, dropped, s = [], {"no_alternative": 0, "heldout": 0, "not_exactly_one": 0, "quota": 0}, seed
    t0 = time.perf_counter()
    while want["same"] + want["other"] > 0:
        env.reset(seed=s)
        s += 1
        task, objs = env.current_task, env.objects
        alts = alternatives(env)
        if task.target not in alts or len(alts) < 2:
            dropped["no_alternative"] += 1
            continue
        if split == "unseen_objects" and objs[task.target].spec.name not in HELDOUT_OBJECTS:
            dropped["heldout"] += 1
            continue
        cat = objs[task.target].spec.category
        kind = "same" if any(objs[k].spec.category is cat for k in alts if k != task.target) else "other"
        if want[kind] == 0:
            dropped["quota"] += 1
            continue
        saved = env.save_state()
        cands, labels = [], []
        for k in alts:
            x = plan_surrogate(expert, env, replace(task, target=k))
            env.restore_state(saved)
            labels.append(int(bool(executor.execute(env, x).success)))
            cands.append(x.astype(np.float32))
        env.restore_state(saved)
        correct = alts.index(task.target)
        if labels[correct] != 1 or sum(labels) != 1:
            dropped["not_exactly_one"] += 1
            continue
        want[kind] -= 1
        scenes.append({"seed": s - 1, "image": env.egocentric_image(), "instruction": task.instruction,
                       "family": task.family, "template_id": task.template_id, "kind": kind, "correct": correct,
                       "objects": [objs[k].spec.name for k in alts],
                       "same_category": [objs[k].spec.category is cat for k in alts], "candidates": cands})
        if len(scenes) % 25 == 0:
            log(f"  {split}: {len(scenes)}/{n_scenes} scenes ({time.perf_counter() - t0:.0f} s)")
    env.close()
    return {"scenes": scenes, "dropped": dropped, "seeds": [seed, s - 1]}


def _catalogue() -> list[str]:
    from envs.tabletop.catalogue import CATALOGUE

    return [o.name for o in CATALOGUE]


def save_split(path: Path, data: dict) -> None:
    """npz of the arrays (images, candidates padded with their lengths) + JSON of the rest; no pickle."""
    sc = data["scenes"]
    cands = [c for s in sc for c in s["candidates"]]
    T = max(len(c) for c in cands)
    padded = np.zeros((len(cands), T, 8), np.float32)
    for i, c in enumerate(cands):
        padded[i, : len(c)] = c
    np.savez_compressed(path.with_suffix(".npz"), images=np.stack([s["image"] for s in sc]), candidates=padded,
                        lengths=np.array([len(c) for c in cands]), counts=np.array([len(s["candidates"]) for s in sc]))
    meta = {"dropped": data["dropped"], "seeds": data["seeds"],
            "scenes": [{k: v for k, v in s.items() if k not in ("image", "candidates")} for s in sc]}
    path.with_suffix(".json").write_text(json.dumps(meta, indent=1))


def load_split(path: Path) -> dict:
    with np.load(path.with_suffix(".npz"), allow_pickle=False) as npz:
        arr = {k: npz[k] for k in npz.files}  # each array read once (an NpzFile decompresses it on every access)
    meta = json.loads(path.with_suffix(".json").read_text())
    starts = np.concatenate([[0], np.cumsum(arr["counts"])])
    for i, s in enumerate(meta["scenes"]):
        s["image"] = arr["images"][i]
        s["candidates"] = [arr["candidates"][j, : arr["lengths"][j]] for j in range(starts[i], starts[i + 1])]
    return meta


def expression_kind(instruction: str, family: str) -> str:
    """How the instruction singles its objects out, read off its words (``envs.tabletop.tasks._noun_phrase``'s
    kinds): ``side`` ("the block on the left"), ``landmark`` ("the can next to the bowl"; a move-near template says
    "next to the {ref}" itself, so there it takes a second one), else ``attribute`` (noun, name or size)."""
    text = f" {instruction.lower()} "
    if " on the left" in text or " on the right" in text:
        return "side"
    if text.count(" next to the ") > (1 if family == "move_near" else 0):
        return "landmark"
    return "attribute"


def score_split(scorer, scenes: list[dict], seed: int) -> dict:
    """Top-1 and pairwise accuracy of the scorer alone, with the real, shuffled and blank images."""
    from reranker.scorer.data import resize_image
    from reranker.scorer.evaluate import BLANK_GREY

    size = tuple(scorer.image_size)
    perm = np.random.default_rng(seed).permutation(len(scenes))
    out = {}
    for variant in ("real", "images_shuffled", "image_blank"):
        top1, chance, pairs = [], [], {"same": [], "other": []}
        by_kind: dict[str, list[float]] = {"same": [], "other": []}
        by_target: dict[str, list[float]] = {}
        by_target_same: dict[str, list[float]] = {}
        by_expression: dict[str, list[float]] = {}
        for i, s in enumerate(scenes):
            image = {"real": s["image"], "images_shuffled": scenes[perm[i]]["image"],
                     "image_blank": np.full_like(s["image"], BLANK_GREY)}[variant]
            p = scorer.score(resize_image(image, size), s["instruction"], s["candidates"])
            c = s["correct"]
            hit = float(int(np.argmax(p)) == c)
            top1.append(hit)
            by_kind[s["kind"]].append(hit)
            by_target.setdefault(s["objects"][c], []).append(hit)
            by_expression.setdefault(expression_kind(s["instruction"], s.get("family", "")), []).append(hit)
            chance.append(1.0 / len(p))
            for j, same in enumerate(s["same_category"]):
                if j != c:
                    won = 1.0 if p[c] > p[j] else 0.5 if p[c] == p[j] else 0.0
                    pairs["same" if same else "other"].append(won)
                    if same:
                        by_target_same.setdefault(s["objects"][c], []).append(won)
        out[variant] = {"top1": _prop(top1), "chance": float(np.mean(chance)),
                        "top1_same_scenes": _prop(by_kind["same"]), "top1_other_scenes": _prop(by_kind["other"]),
                        "pairwise_same": _prop(pairs["same"]), "pairwise_other": _prop(pairs["other"]),
                        "top1_by_target": {k: _prop(v) for k, v in sorted(by_target.items())},
                        "pairwise_same_by_target": {k: _prop(v) for k, v in sorted(by_target_same.items())},
                        "top1_by_expression": {k: _prop(v) for k, v in sorted(by_expression.items())}}
    return out


def _prop(v: list[float]) -> dict:
    n = len(v)
    k = float(np.sum(v))
    lo, hi = wilson(k, n)
    return {"n": n, "value": k / n if n else float("nan"), "ci95": [lo, hi]}


def _fmt(d: dict) -> str:
    return f"{100 * d['value']:.1f}% [{100 * d['ci95'][0]:.1f}, {100 * d['ci95'][1]:.1f}] (n = {d['n']})"


def markdown(results: dict, args) -> str:
    lexicon = "its object lexicon emptied (--no-lexicon)" if args.no_lexicon else "its own object lexicon"
    lines = [f"# Grounding benchmark: {args.checkpoint}, {lexicon}", "",
             f"`{' '.join(args.argv)}` on {platform.node()} ({platform.processor() or platform.machine()}); "
             f"scene seeds from {args.seed}; PMAP alone (no feasibility filter, no consensus). One candidate per "
             "object the verb can act on, exactly one aligned (checked by executing every candidate). Wilson 95% "
             "intervals; n = scenes (top-1) or pairs (pairwise).", "",
             "| split | top-1 | chance | top-1, same-category scenes | pairwise vs same category | "
             "pairwise vs other category | top-1, images shuffled | top-1, blank image |",
             "|---|---|---|---|---|---|---|---|"]
    for split, r in results.items():
        real = r["scores"]["real"]
        lines.append(f"| {split} | {_fmt(real['top1'])} | {100 * real['chance']:.1f}% | "
                     f"{_fmt(real['top1_same_scenes'])} | {_fmt(real['pairwise_same'])} | "
                     f"{_fmt(real['pairwise_other'])} | {_fmt(r['scores']['images_shuffled']['top1'])} | "
                     f"{_fmt(r['scores']['image_blank']['top1'])} |")
    lines += ["", "Top-1 by how the instruction singles the objects out (`expression_kind`: its words): " + "; ".join(
        f"{split}: " + ", ".join(f"{k} {_fmt(v)}" for k, v in r["scores"]["real"]["top1_by_expression"].items())
        for split, r in results.items())]
    held = results.get("unseen_objects")
    if held is not None:
        real = held["scores"]["real"]
        lines += ["", "Held-out objects, per target: " + "; ".join(
            f"{name}: top-1 {_fmt(v)}, pairwise vs same category "
            + (_fmt(real["pairwise_same_by_target"][name]) if name in real["pairwise_same_by_target"] else "-")
            for name, v in real["top1_by_target"].items())]
    lines += ["", "Scenes simulated and dropped per split: "
              + "; ".join(f"{s}: seeds {r['seeds'][0]}-{r['seeds'][1]}, dropped {r['dropped']}"
                          for s, r in results.items())]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    import sys

    import torch

    from reranker.reports import write_report
    from reranker.scorer.model import PMAPScorer

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="reranker/checkpoints/default", help="scorer checkpoint folder")
    ap.add_argument("--scenes", type=int, default=200, help="accepted scenes per split (default 200)")
    ap.add_argument("--splits", nargs="+", default=list(SPLITS), choices=list(SPLITS))
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED, help="first scene seed (default 5,000,000)")
    ap.add_argument("--cache", type=Path, default=Path("data/grounding"), help="folder of the simulated scenes")
    ap.add_argument("--rebuild", action="store_true", help="simulate the scenes again even if cached")
    ap.add_argument("--no-lexicon", action="store_true",
                    help="score with the checkpoint's object lexicon emptied (names read as written)")
    ap.add_argument("--out", type=Path, default=None, help="Markdown report (default: print only)")
    ap.add_argument("--json", type=Path, default=None, help="the figures as JSON")
    args = ap.parse_args(argv)
    args.argv = ["benchmarks/bench_grounding.py", *(sys.argv[1:] if argv is None else argv)]
    torch.set_num_threads(1)
    args.cache.mkdir(parents=True, exist_ok=True)
    scorer = PMAPScorer.from_checkpoint(args.checkpoint)
    if args.no_lexicon:
        scorer.extractor.lexicon = {}
    results = {}
    for i, split in enumerate(args.splits):
        path = args.cache / f"{split}_s{args.seed + i * 1_000_000}_n{args.scenes}"
        if args.rebuild or not path.with_suffix(".npz").is_file():
            print(f"simulating {args.scenes} {split} scenes", flush=True)
            save_split(path, build_split(split, args.scenes, args.seed + i * 1_000_000))
        data = load_split(path)
        results[split] = {"scores": score_split(scorer, data["scenes"], seed=i), "dropped": data["dropped"],
                          "seeds": data["seeds"]}
        r = results[split]["scores"]
        print(f"{split}: top-1 {_fmt(r['real']['top1'])}, pairwise same {_fmt(r['real']['pairwise_same'])}, "
              f"other {_fmt(r['real']['pairwise_other'])}; images shuffled {_fmt(r['images_shuffled']['top1'])}",
              flush=True)
    report = markdown(results, args)
    print(report)
    if args.out:
        write_report(args.out, report)
    if args.json:
        write_report(args.json, json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
