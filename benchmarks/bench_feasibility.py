"""Benchmark of the batched feasibility checker: the same as ``reranker feasibility-bench``.

    .venv/bin/python benchmarks/bench_feasibility.py [--repeats 5 --seed 0] [--report benchmarks/results/feasibility.md]
"""

import sys

from reranker.cli import main

if __name__ == "__main__":
    sys.exit(main(["feasibility-bench", *sys.argv[1:]]))
