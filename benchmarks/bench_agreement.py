"""Feasibility checker vs executed outcome on every candidate a dataset run executed (issue 3 / 5).

    .venv/bin/python benchmarks/bench_agreement.py --scenes data/pmap_sim_hs/.work/scenes

Re-checks each stored candidate with today's checker (``FeasibilityConfig()``) from its stored start
configuration and compares with its stored execution, with the executor's protective stop applied to the
stored maximum TCP tracking error (an execution whose error exceeded ``ExecutorConfig.max_tracking_error_m``
counts as a "blocked" failure). Disagreements:

- infeasible but succeeded: the checker rejects a plan that executed successfully (a false alarm);
- feasible but kinematic failure: the checker accepts a plan whose execution the executor refused or that
  touched the table (``collision``): a miss;
- feasible but stopped: the protective stop halted an accepted plan; the arm pressed against something,
  and since the checker leaves the manipulated objects out of its collision scene on purpose (grasping
  touches them), these are listed apart.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np


def main() -> None:
    from reranker.executor import ExecutorConfig
    from reranker.feasibility import FeasibilityChecker
    from reranker.reports import default_report, write_report

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--scenes", default="data/pmap_sim_hs/.work/scenes",
                    help="folder of a dataset run's executed scenes (generate-dataset's .work/scenes)")
    ap.add_argument("--report", type=Path, default=default_report("agreement"),
                    help="Markdown report file (benchmarks/results/agreement.md updates the tracked figures)")
    args = ap.parse_args()
    limit = ExecutorConfig().max_tracking_error_m
    checker = FeasibilityChecker("panda")
    rows = []
    from reranker.dataset.generate import SceneCache

    cache = SceneCache(Path(args.scenes).parent)  # <out>/.work: scene records as npz (no pickle)
    for f in sorted(cache.dir.glob("*.npz")):
        rec = cache.load(int(f.stem))
        if not rec.candidates:
            continue
        reports = checker.check([c.trajectory.astype(np.float64) for c in rec.candidates], rec.q_start[:7])
        for c, r in zip(rec.candidates, reports, strict=True):
            blocked = c.exec_status == "executed" and c.max_tracking_error_ee_m > limit
            reason = "blocked" if blocked else c.failure_reason
            rows.append((c.family, bool(r.feasible), bool(c.label) and not blocked, reason,
                         tuple(x.value for x in r.reasons), bool(c.feasible), bool(c.label)))
    n = len(rows)
    old_fa = sum(1 for _, _, _, _, _, fo, lo in rows if not fo and lo)
    old_miss = sum(1 for fam, _, _, rs, _, fo, _ in rows if fo and rs in ("infeasible", "collision"))
    fa = [r for r in rows if not r[1] and r[2]]
    miss = [r for r in rows if r[1] and r[3] in ("infeasible", "collision")]
    stopped = [r for r in rows if r[1] and r[3] == "blocked"]
    blocked = sum(r[3] == "blocked" for r in rows)
    lines = ["# Feasibility checker vs execution", "",
             f"`.venv/bin/python benchmarks/bench_agreement.py --scenes {args.scenes}`: {n} executed candidates; "
             f"today's checker re-run on each, the protective stop ({1e3 * limit:.0f} mm) applied to the stored "
             f"tracking errors ({blocked} executions would be stopped).", "",
             "| | checker at generation time (2 mm, manipulability 0.01, no stop) | today's checker and executor |",
             "|---|---|---|",
             f"| infeasible but succeeded (false alarm) | {old_fa} | {len(fa)} |",
             f"| feasible but kinematic failure (miss) | {old_miss} | {len(miss)} |",
             f"| feasible but stopped by the protective stop (object contact) | - | {len(stopped)} |", "",
             "Remaining false alarms by family and reason: "
             + (", ".join(f"{k}: {v}" for k, v in Counter((r[0], r[4]) for r in fa).most_common()) or "none") + ".",
             "", "Remaining misses by family and outcome: "
             + (", ".join(f"{k}: {v}" for k, v in Counter((r[0], r[3]) for r in miss).most_common()) or "none") + ".",
             "", "Stopped, by family (label at generation time): "
             + ", ".join(f"{k}: {v}" for k, v in Counter((r[0], int(r[6])) for r in stopped).most_common()) + "."]
    print("\n".join(lines))
    report = write_report(args.report, "\n".join(lines) + "\n")
    print(f"wrote {report}")


if __name__ == "__main__":
    main()
