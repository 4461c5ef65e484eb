"""Benchmark of the PMAP scorer's candidate scoring on this machine: the same as ``reranker scorer-bench``.

Usage: ``python benchmarks/bench_scorer.py [--config CONFIG] [--repeats 30] [--report benchmarks/results/scorer.md]``.
"""

import sys

from reranker.cli import main

if __name__ == "__main__":
    sys.exit(main(["scorer-bench", *sys.argv[1:]]))
