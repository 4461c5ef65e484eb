"""``reranker feasibility-bench``: run the feasibility benchmark (benchmarks/bench_feasibility.py)."""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

_BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_feasibility.py"


def _run(args: argparse.Namespace) -> int:
    spec = importlib.util.spec_from_file_location("bench_feasibility", _BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    print(module.run_benchmark(args.repeats, args.seed, write=not args.no_write))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("feasibility-bench", help="time the batched feasibility checker (N, T scaling)")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats per size (median reported)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random candidates")
    p.add_argument("--no-write", action="store_true", help="do not write benchmarks/results/feasibility.md")
    p.set_defaults(func=_run)
