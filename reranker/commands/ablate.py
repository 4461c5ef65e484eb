"""``reranker ablate --config configs/ablations/<study>.yaml``: one success-rate study (resumable)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ablate", help="run a success-rate study: CSV, Markdown table and plot with Wilson CIs")
    p.add_argument("--config", type=Path, required=True,
                   help="study YAML: a file, or a shipped study's name (configs/ablations/strategy.yaml)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: outputs/ablations/<name>)")
    p.add_argument("--episodes", type=int, default=None, help="override the number of episodes per arm")
    p.add_argument("--seed", type=int, default=None, help="override the first episode seed")
    p.add_argument("--consensus-weight", type=float, default=None,
                   help="override the study's consensus weight (SelectConfig.consensus_weight; 0: PMAP alone)")
    p.add_argument("--check", choices=("all", "ranked"), default=None,
                   help="override the study's SelectConfig.check (ranked: the checker stops at the best feasible)")
    p.add_argument("--strategies", default=None, help="comma-separated subset of the config's strategies")
    p.add_argument("--scorer", action="append", default=[], metavar="LABEL=DIR",
                   help="scorer checkpoint(s) to compare, repeatable (default: the shipped model)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.ablations import StudyConfig, run_study

    cfg = StudyConfig.from_yaml(args.config)
    if args.episodes is not None:
        cfg = dataclasses.replace(cfg, episodes=args.episodes)
    if args.seed is not None:
        cfg = dataclasses.replace(cfg, seed=args.seed)
    if args.consensus_weight is not None:
        cfg = dataclasses.replace(cfg, consensus_weight=args.consensus_weight)
    if args.check is not None:
        cfg = dataclasses.replace(cfg, check=args.check)
    if args.strategies:
        cfg = dataclasses.replace(cfg, strategies=tuple(args.strategies.split(",")))
    if args.scorer:
        pairs = [c.split("=", 1) for c in args.scorer]
        if any(len(p) != 2 for p in pairs):
            raise SystemExit(f"--scorer takes LABEL=DIR; got {args.scorer}")
        cfg = dataclasses.replace(cfg, checkpoints=dict(pairs))
    out = run_study(cfg, args.out or Path("outputs/ablations") / cfg.name)
    print((out / "results.md").read_text())
    print(f"wrote {out}/results.csv, results.md, results.png")
    return 0
