"""Feasibility checker vs executed outcome: every candidate is checked, then executed in MuJoCo.

    .venv/bin/python benchmarks/bench_agreement.py --scenes 240 --per-scene 16 --report benchmarks/results/agreement.md

In env scenes ``0 .. scenes-1`` (every task family) the VLA-like sampler proposes ``per-scene`` candidates (the
dataset's source). Each is checked from the reset state, then executed from that same state
(``save_state`` / ``restore_state``): a candidate the checker accepts runs the plan ``Reranker.select`` would
hand the robot (``decision.checked_plan``: the checked path, its timed samples checked, retimed if needed); one it
rejects runs the executor's own plan, as an unfiltered policy would. Everything counted is observed in the
execution, nothing is inferred:

- infeasible but succeeded: the checker rejects a plan that executed successfully (a false alarm);
- feasible but kinematic failure: the checker accepts a plan that the robot touched the table with
  (``collision``, MuJoCo's contact sensor) or that could not be timed: a miss;
- feasible but stopped: the executor's protective stop halted an accepted plan (``blocked``: the arm pushed
  against something, an object under the hand: the checker leaves the manipulated objects out on purpose,
  since grasping touches them).

Candidates whose blended plan failed its timed-sample check (and were retimed) are also executed with the
blended plan, to show what that check changes. Writes ``benchmarks/results/agreement.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections import Counter
from pathlib import Path

import numpy as np

from reranker.reports import default_report, write_report


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").is_file() else []:
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _outcome(report) -> str:
    """``success``, or the env's failure reason (``collision``: the robot touched the table), ``blocked`` (the
    protective stop) or ``infeasible`` (the executor could not plan it)."""
    return "success" if report.success else report.failure_reason


def main() -> None:
    import gymnasium as gym

    import envs  # noqa: F401
    from policies.candidates import Observation
    from policies.vla_sampler import VLALikeSampler
    from reranker.decision import checked_plan
    from reranker.executor import Executor
    from reranker.feasibility import FeasibilityChecker

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=240)
    ap.add_argument("--per-scene", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--report", type=Path, default=default_report("agreement"),
                    help="Markdown report file (benchmarks/results/agreement.md updates the tracked figures)")
    args = ap.parse_args()
    checker = FeasibilityChecker("panda")
    executor = Executor(checker.robot)
    env = gym.make("TabletopPanda-v0").unwrapped
    sampler = VLALikeSampler()
    rows = []  # (family, feasible, outcome, reasons)
    retimed = []  # (family, outcome of the checked plan, outcome of the blended plan)
    t0 = time.perf_counter()
    for seed in range(args.scenes):
        obs, _ = env.reset(seed=seed)
        saved = env.save_state()
        q0 = env.joint_positions()
        cands = sampler.sample(Observation.from_env(env, obs["pixels"]), args.per_scene,
                               np.random.default_rng([args.seed, seed]))
        for c, rep in zip(cands, checker.check([c.trajectory for c in cands], q0), strict=True):
            env.restore_state(saved)
            if rep.feasible:
                plan, was_retimed, _ = checked_plan(executor, checker, c.trajectory, q0, rep)
                if plan is None:  # dropped by the timing stage: never sent to the robot
                    rows.append((c.family, True, "not_timed", ()))
                    continue
                r = executor.execute(env, c.trajectory, plan=plan)
                if was_retimed:
                    env.restore_state(saved)
                    blended = executor.execute(env, c.trajectory, q_path=rep.q_path)
                    retimed.append((c.family, _outcome(r), _outcome(blended)))
            else:
                r = executor.execute(env, c.trajectory)
            rows.append((c.family, bool(rep.feasible), _outcome(r), tuple(x.value for x in rep.reasons)))
    env.close()
    minutes = (time.perf_counter() - t0) / 60
    n = len(rows)
    fa = [r for r in rows if not r[1] and r[2] == "success"]
    miss = [r for r in rows if r[1] and r[2] in ("collision", "infeasible", "not_timed")]
    stopped = [r for r in rows if r[1] and r[2] == "blocked"]
    ok = [r for r in rows if r[1] and r[2] == "success"]
    lines = ["# Feasibility checker vs execution", "",
             f"Command: `.venv/bin/python benchmarks/bench_agreement.py --scenes {args.scenes} "
             f"--per-scene {args.per_scene} --seed {args.seed} --report {args.report}`  ",
             f"Machine: {cpu_name()}, {os.cpu_count()} cores, no GPU, Python {platform.python_version()}; "
             f"{minutes:.1f} min (other jobs shared the cores).", "",
             f"{n} VLA-like sampler candidates in {args.scenes} scenes, each checked and then executed in MuJoCo from "
             f"the same reset state ({sum(r[1] for r in rows)} accepted, {sum(not r[1] for r in rows)} rejected); "
             "every count is an observed execution outcome.", "",
             "| | count |", "|---|---|",
             f"| accepted and succeeded | {len(ok)} |",
             f"| infeasible but succeeded (false alarm) | {len(fa)} |",
             f"| feasible but kinematic failure (miss: table contact in MuJoCo, or not timed) | {len(miss)} |",
             f"| feasible but stopped by the protective stop (object contact) | {len(stopped)} |",
             f"| accepted, executed, other task failure (wrong object, missed grasp...) | "
             f"{sum(r[1] for r in rows) - len(ok) - len(miss) - len(stopped)} |", "",
             "False alarms by family and reason: "
             + (", ".join(f"{k}: {v}" for k, v in Counter((r[0], r[3]) for r in fa).most_common()) or "none") + ".", "",
             "Misses by family and outcome: "
             + (", ".join(f"{k}: {v}" for k, v in Counter((r[0], r[2]) for r in miss).most_common()) or "none") + ".",
             "",
             "Stopped, by family: "
             + (", ".join(f"{k}: {v}" for k, v in Counter(r[0] for r in stopped).most_common()) or "none") + ".", "",
             f"Accepted candidates whose blended plan failed its timed-sample check and were retimed: {len(retimed)}; "
             "outcome of the retimed plan vs the blended one: "
             + (", ".join(f"{k}: {v}" for k, v in Counter((r[1], r[2]) for r in retimed).most_common()) or "none")
             + "."]
    write_report(args.report, "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
