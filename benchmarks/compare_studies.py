"""Two runs of one success-rate study, episode by episode: successes, the episodes whose outcome differs, and those
whose arm chose another candidate (another p(aligned) of the winner).

    .venv/bin/python benchmarks/compare_studies.py outputs/ablations/tune_all outputs/ablations/tune_ranked \\
        [--arm shipped/reranker/N=16] [--report benchmarks/results/ranked_check.md --title "..."]

Each folder is a ``reranker ablate`` output (its ``results.csv``); the two must share their episode seeds.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path


def load(folder: Path, arm: str | None) -> dict[int, dict]:
    with open(folder / "results.csv") as f:
        rows = [r for r in csv.DictReader(f) if arm is None or r["arm"] == arm]
    arms = {r["arm"] for r in rows}
    if len(arms) != 1:
        raise SystemExit(f"{folder}: pass --arm, one of {sorted(arms)}" if arms else f"{folder}: no rows for {arm}")
    return {int(r["seed"]): r for r in rows}


def compare(a: dict[int, dict], b: dict[int, dict]) -> dict:
    if set(a) != set(b):
        raise SystemExit(f"the two runs have other episode seeds: {sorted(set(a) ^ set(b))[:10]} ...")
    seeds = sorted(a)
    return {"episodes": len(seeds), "success_a": sum(int(a[s]["success"]) for s in seeds),
            "success_b": sum(int(b[s]["success"]) for s in seeds),
            "outcome_differs": [s for s in seeds if a[s]["success"] != b[s]["success"]],
            "other_winner": [s for s in seeds if a[s]["p_chosen"] != b[s]["p_chosen"]]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--arm", default=None, help="the arm to compare (default: the only one)")
    ap.add_argument("--report", type=Path, default=None, help="append a Markdown row to this file")
    ap.add_argument("--title", default="", help="the row's label in --report")
    args = ap.parse_args()
    c = compare(load(args.a, args.arm), load(args.b, args.arm))
    n = c["episodes"]
    line = (f"| {args.title or args.b.name} | `{args.a}` vs `{args.b}` | {n} | {c['success_a']} / {c['success_b']} | "
            f"{len(c['outcome_differs'])} {c['outcome_differs'][:8]} | {len(c['other_winner'])} |")
    print(f"{n} episodes: success {c['success_a']} vs {c['success_b']}; outcome differs in "
          f"{len(c['outcome_differs'])} {c['outcome_differs']}; another winner in {len(c['other_winner'])}")
    if args.report is not None:
        new = not args.report.is_file()
        with open(args.report, "a") as f:
            if new:
                f.write("| runs | folders | episodes | success (a / b) | outcome differs (seeds) | another winner |\n"
                        "|---|---|---|---|---|---|\n")
            f.write(line + "\n")


if __name__ == "__main__":
    main()
