"""Benchmark of the PMAP scorer's candidate scoring on this machine; writes benchmarks/results/scorer.md.

Usage: ``python benchmarks/bench_scorer.py [--config CONFIG] [--repeats 30]`` (same as ``reranker scorer-bench``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from reranker.scorer.bench import main

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=None)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "scorer.md"))
    args = parser.parse_args()
    sys.exit(main(out=args.out, config=args.config, repeats=args.repeats))
