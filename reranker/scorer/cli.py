"""Scorer subcommands of ``reranker``: scorer-train, scorer-eval, scorer-multiseed, scorer-bench.

Examples::

    reranker scorer-train --config configs/scorer/tiny.yaml --out runs/tiny
    reranker scorer-train --config configs/scorer/tiny.yaml --out runs/tiny --resume
    accelerate launch --cpu --num_processes 2 -m reranker.cli scorer-train --config ... --out ...
    reranker scorer-eval --scorer runs/tiny/best --split test --by failure_family
    reranker scorer-multiseed --config configs/scorer/tiny.yaml --out runs/ms --seeds 0 1 2 3 4
    reranker scorer-bench --report benchmarks/results/scorer.md

``--set section.key=value`` overrides any config value (parsed as YAML), e.g.
``--set model.mtf.use_s4=false --set train.epochs=5``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from reranker.reports import default_report


def _config(args):
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.scorer.config import _deep_merge, load_config, parse_override

    overrides: dict = {}
    for text in args.set or ():
        overrides = _deep_merge(overrides, parse_override(text))
    return load_config(args.config, overrides)


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True,
                   help="scorer config YAML: a file, or a shipped config's name (configs/scorer/tiny.yaml)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config value, parsed as YAML (train.epochs=5); repeatable")


def _train(args) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.scorer.data import load_split
    from reranker.scorer.train import train

    cfg = _config(args)
    tr = load_split(cfg.data, cfg.data.train_split, cfg.input_image_size)
    va = load_split(cfg.data, cfg.data.val_split, cfg.input_image_size)
    extractor = None
    if args.trust_remote_code:  # the user's explicit permission for the encoder folders to run their own code
        from reranker.scorer.model import build_extractor

        extractor = build_extractor(cfg, trust_remote_code=True)
    result = train(cfg, tr, va, args.out, resume=args.resume, progress=not args.quiet, extractor=extractor)
    print(f"best validation accuracy {result.best_val_accuracy:.4f}; best model in {result.best_dir}")
    return 0


def _evaluate(args) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.scorer.checkpoint import read_config
    from reranker.scorer.config import _deep_merge, from_dict, parse_override, to_dict
    from reranker.scorer.data import load_split
    from reranker.scorer.evaluate import evaluate_checkpoint

    cfg = read_config(args.scorer)
    if args.set:
        d = to_dict(cfg)
        for text in args.set:
            d = _deep_merge(d, parse_override(text))
        cfg = from_dict(type(cfg), d)
    ds = load_split(cfg.data, args.split, cfg.input_image_size)
    out = evaluate_checkpoint(args.scorer, ds, family_key=args.by)
    m = out["metrics"]
    print(f"{args.split}: n={m['n']} accuracy {m['accuracy'] * 100:.1f}%  precision {m['precision']:.3f}  "
          f"recall {m['recall']:.3f}  ROC-AUC {m['roc_auc']:.3f}  ECE {m['ece']:.3f}  "
          f"TP {m['tp']} TN {m['tn']} FP {m['fp']} FN {m['fn']}")
    for fam, r in out.get("per_family", {}).items():
        print(f"  {args.by}={fam}: n={r['n']} accuracy {r['accuracy'] * 100:.1f}%")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


def _multiseed(args) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.scorer.data import load_split
    from reranker.scorer.train import multiseed

    cfg = _config(args)
    data, size = cfg.data, cfg.input_image_size
    tr, va, te = (load_split(data, s, size) for s in (data.train_split, data.val_split, data.test_split))
    multiseed(cfg, tr, va, te, args.out, seeds=args.seeds, progress=not args.quiet)
    return 0


def _bench(args) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.scorer.bench import main as bench_main

    return bench_main(out=args.report, config=args.config, repeats=args.repeats)


def register(subparsers) -> None:
    p = subparsers.add_parser("scorer-train", help="train the PMAP scorer (resumable, accelerate-ready)")
    _add_config_args(p)
    p.add_argument("--out", required=True, help="run folder (best/, last/, history.json)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--trust-remote-code", action="store_true",
                   help="let the text encoder's folder run the Python code it ships (Stella needs it; default: off)")
    p.set_defaults(func=_train)

    p = subparsers.add_parser("scorer-eval",
                              help="metrics of a checkpoint on a split (acc, P/R, AUC, ECE, TP/TN/FP/FN)")
    p.add_argument("--scorer", required=True, help="scorer checkpoint folder (or its model.safetensors)")
    p.add_argument("--split", default="test", help="dataset split of the checkpoint's data config")
    p.add_argument("--by", default="failure_family", help="metadata key for per-family accuracy ('' to skip)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a value of the checkpoint's config, e.g. data.source; repeatable")
    p.add_argument("--json", help="also write the results to this JSON file")
    p.set_defaults(func=_evaluate)

    p = subparsers.add_parser("scorer-multiseed", help="train/evaluate over seeds, report mean +- std (Table 2)")
    _add_config_args(p)
    p.add_argument("--out", required=True, help="output folder: one run folder per seed and the summary")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="training seeds")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_multiseed)

    p = subparsers.add_parser("scorer-bench", help="scoring latency for N = 1, 16, 64 candidates and FLOP rate")
    p.add_argument("--report", type=Path, default=default_report("scorer"),
                   help="Markdown report file (benchmarks/results/scorer.md updates the tracked figures)")
    p.add_argument("--config", default=None,
                   help="config to time (default: configs/scorer/default.yaml and configs/scorer/slim.yaml)")
    p.add_argument("--repeats", type=int, default=30, help="timed calls per N; medians and minima reported")
    p.set_defaults(func=_bench)
