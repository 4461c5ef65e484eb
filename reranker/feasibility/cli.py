"""``reranker feasibility-bench``: time the batched feasibility checker (``reranker.feasibility.bench``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from reranker.reports import default_report, write_report


def _run(args: argparse.Namespace) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.feasibility.bench import run_benchmark

    text = run_benchmark(args.repeats, args.seed)
    print(text)
    print(f"wrote {write_report(args.report, text)}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("feasibility-bench", help="time the batched feasibility checker (N, T scaling)")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats per (N, T) size; the median is reported")
    p.add_argument("--seed", type=int, default=0, help="seed of the random candidate joint paths")
    p.add_argument("--report", type=Path, default=default_report("feasibility"),
                   help="Markdown report file (benchmarks/results/feasibility.md updates the tracked figures)")
    p.set_defaults(func=_run)
