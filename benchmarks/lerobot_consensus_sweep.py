"""The LeRobot loop's winners under other consensus weights, from the decisions one run recorded.

    OMP_NUM_THREADS=1 HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_lerobot.py --episodes 60 --seed 500 --n 16 \\
        --skip-base --decisions outputs/diag/tuning500_decisions.json
    .venv/bin/python benchmarks/lerobot_consensus_sweep.py outputs/diag/tuning500_decisions.json \\
        --report benchmarks/results/lerobot_consensus.md

A decision's total is ``log p_cal + w * log density`` (``reranker.decision``), so one run recorded at weight ``w0``
gives every candidate's consensus term, ``(total - log p) / w0``, and the winner under any other weight, on the
same proposals (a first decision's proposals depend only on (seed, rollout, env, step): the first decision of
every episode is the same whatever the weight). Later decisions follow the motions the recorded winners made, so
their figures are what the recorded episodes would have chosen there, not what another weight's episodes would
have met. The recorded p and totals are rounded to 1e-4: ties are broken by candidate index here (by the collision
margin in the decision), which can differ when two candidates' rounded totals are equal. Success needs the
execution: rerun ``bench_lerobot.py`` with ``--consensus-weight``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

WEIGHTS = (1.0, 0.5, 0.25, 0.0)


def winner(record: dict, w: float, w0: float) -> int | None:
    """The feasible candidate with the best total under weight ``w`` (lowest index on a tie), None if none is."""
    best, best_total = None, -math.inf
    for i, (p, ok, t) in enumerate(zip(record["p_aligned"], record["feasible"], record["total"], strict=True)):
        if not ok or t is None or not math.isfinite(t):
            continue
        lp = math.log(max(p, 1e-300))
        total = lp + (w / w0) * (t - lp) if w0 > 0 else lp
        if total > best_total:
            best, best_total = i, total
    return best


def sweep(records: list[dict], w0: float, weights=WEIGHTS) -> dict[float, dict[str, list[int]]]:
    """Per weight: [on target, executed] at the episodes' first decisions and at the later ones."""
    out = {}
    for w in weights:
        counts = {"first": [0, 0], "later": [0, 0]}
        for r in records:
            if r["winner"] is None or not r["objects"]:
                continue
            i = winner(r, w, w0)
            if i is None:
                continue
            c = counts["first" if r["step"] == 0 else "later"]
            c[0] += r["objects"][i] == r["target"]
            c[1] += 1
        out[w] = counts
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("decisions", type=Path, nargs="+", help="bench_lerobot.py --decisions files")
    ap.add_argument("--recorded-weight", type=float, default=1.0, help="the consensus weight of the recorded run")
    ap.add_argument("--report", type=Path, default=None, help="Markdown report to write")
    args = ap.parse_args()
    from reranker.reports import write_report

    files = " ".join(str(f) for f in args.decisions)
    lines = ["# LeRobot loop: the winner for the instruction's object under other consensus weights", "",
             f"`.venv/bin/python benchmarks/lerobot_consensus_sweep.py {files}` (runs recorded at weight "
             f"{args.recorded_weight:g}; how it is recomputed and what that leaves out: the script's docstring).", "",
             "| decisions of | consensus weight | first decisions on the instruction's object | later decisions |",
             "|---|---:|---|---|"]
    for path in args.decisions:
        for run in json.loads(path.read_text()):
            for w, c in sweep(run["records"], args.recorded_weight).items():
                (f, nf), (lt, nl) = c["first"], c["later"]
                lines.append(f"| `{path.name}` | {w:g} | {f}/{nf} | {lt}/{nl} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.report is not None:
        print(f"wrote {write_report(args.report, text)}")


if __name__ == "__main__":
    main()
