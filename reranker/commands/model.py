"""``reranker build-model``: train, evaluate over seeds, calibrate and ship the default scorer.

For each seed: train on the dataset's ``train`` split with model selection on ``val``, evaluate on
``test``, ``test_unseen_templates`` and ``test_unseen_objects``; report mean ± std over seeds (the
paper's Table 2 layout) with the confusion matrix. The seed whose best model has the highest validation
accuracy (``shipped_seed``; ``--ship-seed`` names another) is calibrated by temperature scaling on ``val`` and
copied, with a model card, to ``--ship`` (default
``reranker/checkpoints/default``, the model ``reranker.select`` (``reranker.decision``) loads). Runs are
resumable: a seed whose run folder holds a finished model is not retrained.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
from pathlib import Path

EVAL_SPLITS = ("test", "test_unseen_templates", "test_unseen_objects")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("build-model", help="train over seeds, evaluate, calibrate and ship the default scorer")
    p.add_argument("--config", type=Path, default=Path("configs/scorer/shipped.yaml"),
                   help="scorer config (a file, or a shipped config's name)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4],
                   help="training seeds; the one with the best validation accuracy is calibrated and shipped")
    p.add_argument("--ship-seed", type=int, default=None,
                   help="ship this seed's model instead (one of --seeds)")
    p.add_argument("--runs", type=Path, default=Path("runs/build-model"),
                   help="folder of the per-seed run folders (resumable: finished seeds are not retrained)")
    p.add_argument("--ship", type=Path, default=None,
                   help="folder the calibrated model is copied to (default: reranker/checkpoints/default, the shipped "
                        "scorer)")
    p.set_defaults(func=run)


def shipped_seed(per_seed: list[dict]) -> int:
    """The seed to ship: the highest ``best_val_accuracy`` (model selection on the validation split only), the
    first listed on a tie."""
    if not per_seed:
        raise ValueError("no trained seed to ship: --seeds is empty")
    return max(per_seed, key=lambda s: s["best_val_accuracy"])["seed"]  # max keeps the first of equal keys


def _metrics_table(per_seed: list[dict]) -> dict:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.scorer.evaluate import summarize_seeds

    out = {}
    for split in EVAL_SPLITS:
        rows = [{**s[split]["metrics"], **{f"within_scene_{k}": v for k, v in s[split].get("within_scene", {}).items()}}
                for s in per_seed if split in s]
        if rows:
            out[split] = summarize_seeds([{k: v for k, v in r.items() if isinstance(v, (int, float))} for r in rows])
    return out


def run(args: argparse.Namespace) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.calibration import calibrate_checkpoint
    from reranker.decision import DEFAULT_CHECKPOINT
    from reranker.scorer.config import load_config
    from reranker.scorer.data import load_split
    from reranker.scorer.evaluate import evaluate_checkpoint
    from reranker.scorer.train import train

    if args.ship_seed is not None and args.ship_seed not in args.seeds:
        raise SystemExit(f"--ship-seed {args.ship_seed} is not one of --seeds {args.seeds}")
    base = load_config(args.config)
    size = base.input_image_size
    splits = {s: load_split(base.data, s, size) for s in ("train", "val", *EVAL_SPLITS)}
    per_seed = []
    for seed in args.seeds:
        cfg = dataclasses.replace(base, train=dataclasses.replace(base.train, seed=seed))
        run_dir = args.runs / f"seed{seed}"
        result_file = run_dir / "eval.json"
        if result_file.is_file():
            per_seed.append(json.loads(result_file.read_text()))
            continue
        res = train(cfg, splits["train"], splits["val"], run_dir, resume=(run_dir / "last").is_dir())
        ev = {"seed": seed, "best_val_accuracy": res.best_val_accuracy,
              "val": evaluate_checkpoint(res.best_dir, splits["val"], family_key="candidate_family")}
        for s in EVAL_SPLITS:
            ev[s] = evaluate_checkpoint(res.best_dir, splits[s], family_key="candidate_family")
        result_file.write_text(json.dumps(ev, indent=2))
        per_seed.append(ev)
        m = ev["test"]["metrics"]
        print(f"seed {seed}: val {res.best_val_accuracy:.3f}  test acc {m['accuracy']:.3f}  "
              f"unseen templates {ev['test_unseen_templates']['metrics']['accuracy']:.3f}  "
              f"unseen objects {ev['test_unseen_objects']['metrics']['accuracy']:.3f}  within-scene pairs "
              f"{ev['test'].get('within_scene', {}).get('pairwise_accuracy', float('nan')):.3f}", flush=True)
    summary = _metrics_table(per_seed)
    chosen = shipped_seed(per_seed) if args.ship_seed is None else args.ship_seed
    best = args.runs / f"seed{chosen}" / "best"
    cal = calibrate_checkpoint(best, splits["val"], splits["test"])
    ship = args.ship or DEFAULT_CHECKPOINT
    if ship.exists():
        shutil.rmtree(ship)
    shutil.copytree(best, ship, ignore=shutil.ignore_patterns("train_state.safetensors"))
    card = {"config": str(args.config), "seeds": args.seeds, "shipped_seed": chosen,
            "shipped_by": "validation accuracy" if args.ship_seed is None else "--ship-seed",
            "command": f"reranker build-model --config {args.config} --seeds {' '.join(map(str, args.seeds))}",
            "data": base.data.options, "lexicon": base.encoders.lexicon, "summary_mean_std": summary,
            "per_seed": per_seed, "calibration": cal}
    (ship / "metrics.json").write_text(json.dumps(card, indent=2) + "\n")
    data_card = dataset_card(base.data.options)
    if data_card is not None:  # the dataset card travels with the model
        (ship / "DATASET.md").write_text(data_card)
    from reranker.hub import card as model_card
    from reranker.scorer.hub import TAGS, USAGE

    ref = "reranker/checkpoints/default" if ship.resolve() == DEFAULT_CHECKPOINT.resolve() else str(args.ship)
    (ship / "README.md").write_text(model_card(_card_markdown(card) + "\n" + USAGE.format(ref=ref), tags=TAGS))
    print((ship / "README.md").read_text())
    return 0


def dataset_card(options: dict) -> str | None:
    """The card of the training data of ``data.options``: ``<root>/README.md``, followed by the ``train`` split's
    card of each ``extra_train`` folder; None when the root has none."""
    root_card = Path(str(options.get("root", ""))) / "README.md"
    if not root_card.is_file():
        return None
    text = root_card.read_text()
    for extra in options.get("extra_train", ()):
        extra_card = Path(str(extra)) / "train" / "README.md"
        if extra_card.is_file():
            text += f"\n\n# Extra training data: `{extra}` (`data.options.extra_train`)\n\n{extra_card.read_text()}"
    return text


def _card_markdown(card: dict) -> str:
    lines = ["# Default PMAP scorer", "",
             f"Trained with `{card['command']}` (config `{card['config']}`, data {card['data']}).", "",
             f"Shipped: the seed-{card['shipped_seed']} model, "
             + ("named by --ship-seed" if card.get("shipped_by") == "--ship-seed"
                else "the best of the seeds on the validation split") + ", calibrated by "
             f"temperature scaling (T = {card['calibration']['temperature']:.3f}).", "",
             "| split | accuracy (mean ± std over seeds) | ROC-AUC | ECE | within-scene pairwise accuracy |",
             "|---|---|---|---|---|"]
    for split, m in card["summary_mean_std"].items():
        w = m.get("within_scene_pairwise_accuracy")
        lines.append(f"| {split} | {100 * m['accuracy']['mean']:.1f} ± {100 * m['accuracy']['std']:.1f} % | "
                     f"{m['roc_auc']['mean']:.3f} ± {m['roc_auc']['std']:.3f} | {m['ece']['mean']:.3f} | "
                     + (f"{100 * w['mean']:.1f} ± {100 * w['std']:.1f} % |" if w else "- |"))
    lexicon = card.get("lexicon") or {}
    lines += ["", "Object lexicon (`encoders.lexicon`: each name is read as its phrase, in training and inference; "
              "`PMAPScorer.extend_lexicon` adds objects): "
              + ("; ".join(f"{k} -> {v}" for k, v in lexicon.items()) if lexicon else "none (names read as written)")
              + "."]
    lines += ["", "Within-scene pairwise accuracy: over pairs of an aligned and a misaligned candidate of the same "
              "scene, how often the aligned one scores higher (what reranking needs)."]
    c = card["calibration"]
    lines += ["", f"ECE on val: {c['val']['ece_before']:.3f} before, {c['val']['ece_after']:.3f} after calibration"
              + (f"; on test: {c['test']['ece_before']:.3f} before, {c['test']['ece_after']:.3f} after." if "test" in c
                 else "."), "", "Confusion matrix of the shipped model on test (TP / TN / FP / FN): "]
    shipped = next(s for s in card["per_seed"] if s["seed"] == card["shipped_seed"])
    m0 = shipped["test"]["metrics"]
    lines[-1] += f"{m0['tp']} / {m0['tn']} / {m0['fp']} / {m0['fn']}."
    lines += ["", "## Input reliance", "",
              "Accuracy of the shipped model with one input replaced (shuffled across the split's samples, or blank: a "
              "grey image, the instruction \".\", the first waypoint held); a scorer that does not read an input loses "
              "nothing when it is shuffled.", "",
              "| split | real | images shuffled | blank image | instructions shuffled | blank instruction | "
              "trajectories shuffled | blank trajectory |", "|---|---|---|---|---|---|---|---|"]
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.scorer.evaluate import RELIANCE_VARIANTS

    for split in ("val", *EVAL_SPLITS):
        r = shipped.get(split, {}).get("reliance")
        if r:
            lines.append(f"| {split} | {100 * r['accuracy']:.1f}% | "
                         + " | ".join(f"{100 * r[v]['accuracy']:.1f}% ({-100 * r[v]['drop']:+.1f})"
                                      for v in RELIANCE_VARIANTS)
                         + " |")
    return "\n".join(lines) + "\n"
