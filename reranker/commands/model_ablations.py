"""``reranker model-ablations``: the paper's model ablations (Tables 3-5) as accuracy and as success rate.

Every variant (the full model ``--full``, default ``configs/scorer/shipped.yaml`` on the default-size
dataset ``data/pmap_sim``, and each overlay of ``--variants``, default ``configs/scorer/ablations/*.yaml``,
applied on top of it: another base config is another ``--full``) is trained on the same data with the
same seed (resumable: a variant whose run folder holds ``eval.json``
is not retrained), evaluated on the test splits
(accuracy, ROC-AUC, within-scene pairwise accuracy), and then every best checkpoint drives the
pipeline (feasibility + scorer, ``reranker`` strategy) on the same seeded evaluation episodes
(``reranker.ablations.run_study`` with one arm per checkpoint). Writes ``<out>/models.md`` (one
table: accuracy and success rate side by side), ``<out>/models.csv`` and the study's plot.

    reranker model-ablations --episodes 20
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
from pathlib import Path

from reranker.resources import config_path

FULL = Path("configs/scorer/shipped.yaml")
VARIANTS = Path("configs/scorer/ablations")
TABLE = {  # variant file stem -> (paper table, row label)
    "full": ("3-5", "S4 + transformer at d' = 128 (16 epochs unless --epochs), trj-img then txt-it, glimpses "
                    "(contact keyframe), colour-invariant attribute heads (per-pixel colour, footprint targets, "
                    "colour and category words, main-path dropout), intent heads, object lexicon, ranking loss "
                    "(shipped)"),
    "no_intent": ("-", "without the intent heads (the recipe shipped two before)"),
    "previous_default": ("-", "the scorer shipped three before: d' = 256, grasp keyframe, CNN colour, nearest targets, "
                              "learned category, no main-path dropout"),
    "wide": ("-", "d' = 256 and the glimpse CNN twice as wide (2.8x the arithmetic)"),
    "no_main_dropout": ("-", "without main-path dropout"),
    "cnn_glimpse_colour": ("-", "the glimpse's colour from a CNN, not per pixel"),
    "nearest_targets": ("-", "the heads' targets from the nearest object's centre, not the footprints"),
    "grasp_keyframe": ("-", "the glimpse at the first closed waypoint, not where the gripper acts"),
    "learned_text_category": ("-", "the instruction's category from a learned classifier, not the category nouns"),
    "own_head_gradients": ("-", "+ heads trained on their own targets alone (not shipped)"),
    "workspace": ("-", "+ the workspace channels: depth below the table, distance beyond the reach (not shipped)"),
    "no_lexicon": ("-", "without the object lexicon (names read as written)"),
    "learned_text_colour": ("-", "the instruction's colour from a learned classifier, not the colour words"),
    "no_colour_invariant": ("-", "attribute heads, the main path seeing true colours"),
    "no_attributes": ("-", "glimpses without the attribute heads"),
    "no_glimpse": ("-", "without glimpses (the paper's MTF + TCI)"),
    "mtf_s4_only": ("3", "MTF: S4 only"),
    "mtf_transformer_only": ("3", "MTF: transformer only"),
    "mtf_fc": ("3", "MTF: neither (fully connected)"),
    "tci_no_traj_image": ("4", "TCI without trajectory-image cross-attention"),
    "order_txt_img": ("5", "order: CrossAttn(txt, img), then trj"),
    "order_trj_txt": ("5", "order: CrossAttn(trj, txt), then img"),
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("model-ablations", help="train the paper's model ablations; accuracy and pipeline success rate")
    p.add_argument("--full", type=Path, default=FULL, help="the full model's config (the row 'full')")
    p.add_argument("--variants", type=Path, default=VARIANTS,
                   help="folder of the variants' overlays (*.yaml), each applied on top of --full")
    p.add_argument("--configs", type=Path, nargs="*", default=None,
                   help="explicit full configs instead of --full and its overlays")
    p.add_argument("--out", type=Path, default=Path("outputs/model_ablations"),
                   help="output folder: models.md, models.csv, models.png and the pipeline study")
    p.add_argument("--runs", type=Path, default=Path("runs/model_ablations"),
                   help="folder of the variants' training runs (resumable)")
    p.add_argument("--episodes", type=int, default=40, help="pipeline episodes per variant")
    p.add_argument("--n", type=int, default=16, help="candidate trajectories per decision")
    p.add_argument("--seed", type=int, default=0, help="training seed of every variant")
    p.add_argument("--epochs", type=int, default=None, help="override every variant's epochs (same for all)")
    p.add_argument("--consensus-weight", type=float, default=1.0,
                   help="SelectConfig.consensus_weight of the pipeline runs (0: the scorer alone ranks)")
    p.set_defaults(func=run)


def _name(path: Path, full: Path = FULL) -> str:
    return "full" if config_path(path).resolve() == config_path(full).resolve() else Path(path).stem


def variant_configs(full: Path = FULL, variants: Path = VARIANTS, configs: list[Path] | None = None):
    """``(name, file, ScorerConfig)`` of every variant: the full model, then each overlay on top of it (or
    the explicit full ``configs``); files may be shipped configs' names (``reranker.resources``)."""
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.scorer.config import load_config, read_overlay

    if configs:
        return [(_name(Path(c), full), config_path(c), load_config(config_path(c))) for c in configs]
    full_path = config_path(full)
    out = [("full", full_path, load_config(full_path))]
    for overlay in sorted(config_path(variants, directory=True).glob("*.yaml")):
        out.append((overlay.stem, overlay, load_config(full_path, read_overlay(overlay))))
    return out


def run(args: argparse.Namespace) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.ablations import StudyConfig, plot_accuracy_and_success, run_study, summarize
    from reranker.commands.model import EVAL_SPLITS
    from reranker.scorer.data import load_split
    from reranker.scorer.evaluate import evaluate_checkpoint
    from reranker.scorer.train import train

    rows, checkpoints, splits_cache, roots = [], {}, {}, set()
    for name, path, cfg in variant_configs(args.full, args.variants, args.configs):
        roots.add(str(cfg.data.options.get("root", cfg.data.source)))
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed=args.seed,
                                                                 epochs=args.epochs or cfg.train.epochs))
        key = (json.dumps(cfg.data.options, sort_keys=True), cfg.data.source, tuple(cfg.input_image_size))
        if key not in splits_cache:
            splits_cache[key] = {s: load_split(cfg.data, s, cfg.input_image_size)
                                 for s in ("train", "val", *EVAL_SPLITS)}
        splits = splits_cache[key]
        run_dir = args.runs / name
        result = run_dir / "eval.json"
        if result.is_file():
            ev = json.loads(result.read_text())
        else:
            if (run_dir / "done").is_file():  # trained elsewhere (e.g. build-model's seed run, linked here)
                best_dir, best_val = run_dir / "best", float("nan")
            else:
                print(f"== {name}: training ({path})", flush=True)
                res = train(cfg, splits["train"], splits["val"], run_dir, resume=(run_dir / "last").is_dir())
                best_dir, best_val = res.best_dir, res.best_val_accuracy
                (run_dir / "done").write_text("trained\n")
            ev = {"config": str(path), "best_val_accuracy": best_val, "best_dir": str(best_dir)}
            for s in EVAL_SPLITS:
                ev[s] = evaluate_checkpoint(best_dir, splits[s], family_key="candidate_family")
            result.write_text(json.dumps(ev, indent=2))
        checkpoints[name] = ev["best_dir"]
        rows.append((name, ev))
    study = StudyConfig(name="model_ablations", episodes=args.episodes, strategies=("reranker",), n_values=(args.n,),
                        checkpoints=checkpoints, threshold=0.0, x_axis="checkpoint",
                        consensus_weight=args.consensus_weight)
    table = {t["checkpoint"]: t for t in summarize(run_study(study, args.out), study)}
    args.out.mkdir(parents=True, exist_ok=True)
    lines = [f"# Model ablations (paper Tables 3-5) on {', '.join(f'`{r}`' for r in sorted(roots))}", "",
             f"`reranker model-ablations --episodes {args.episodes} --n {args.n} --seed {args.seed}"
             + (f" --full {args.full} --variants {args.variants}" if (args.full, args.variants) != (FULL, VARIANTS)
                else "")
             + (f" --epochs {args.epochs}" if args.epochs else "")
             + (f" --consensus-weight {args.consensus_weight:g}" if args.consensus_weight != 1.0 else "")
             + "`: every variant "
             f"trained with seed {args.seed}" + (f" for {args.epochs} epochs" if args.epochs else "")
             + " on the same data; accuracy on the test splits; success rate of the "
             f"pipeline (feasibility + that scorer + consensus weight {args.consensus_weight:g}, N = {args.n}, no "
             f"abstention) on {args.episodes} seeded evaluation "
             "episodes (the same for every variant), 95% Wilson interval.", "",
             "| table | variant | test acc | unseen templates acc | unseen objects acc | test ROC-AUC | "
             "within-scene pairwise acc | success rate | 95% CI |", "|---|---|---|---|---|---|---|---|---|"]
    with open(args.out / "models.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["variant", "test_accuracy", "unseen_templates_accuracy", "unseen_objects_accuracy", "test_roc_auc",
                    "within_scene_pairwise", "success_rate", "ci_low", "ci_high"])
        for name, ev in rows:
            t = table.get(name, {})
            acc = [ev[s]["metrics"]["accuracy"] for s in EVAL_SPLITS]
            ws = ev["test"].get("within_scene", {}).get("pairwise_accuracy", float("nan"))
            w.writerow([name, *acc, ev["test"]["metrics"]["roc_auc"], ws, t.get("rate"), t.get("ci_low"),
                        t.get("ci_high")])
            tab, label = TABLE.get(name, ("-", name))
            lines.append(f"| {tab} | {label} | {100 * acc[0]:.1f}% | {100 * acc[1]:.1f}% | {100 * acc[2]:.1f}% | "
                         f"{ev['test']['metrics']['roc_auc']:.3f} | {100 * ws:.1f}% | "
                         + (f"{t['successes']}/{t['episodes']} = {100 * t['rate']:.1f}% | "
                            f"[{100 * t['ci_low']:.1f}, {100 * t['ci_high']:.1f}] |" if t else "- | - |"))
    (args.out / "models.md").write_text("\n".join(lines) + "\n")
    done = [(name, ev) for name, ev in rows if name in table]
    plot_accuracy_and_success([name for name, _ in done], [ev["test"]["metrics"]["accuracy"] for _, ev in done],
                              [table[n]["successes"] for n, _ in done], [table[n]["episodes"] for n, _ in done],
                              args.out / "models.png", f"model ablations: N = {args.n} candidates, "
                              f"{args.episodes} episodes per variant")
    print((args.out / "models.md").read_text())
    return 0

