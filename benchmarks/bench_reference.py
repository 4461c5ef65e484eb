"""The batched feasibility checker against the independent reference (``reranker.feasibility.reference``).

    .venv/bin/python benchmarks/bench_reference.py --generated 1200 --scenes 25 --dips 200 \\
        --report benchmarks/results/reference.md

Three sets, every candidate checked by both from the same start configuration:

- generated: ``policies.adversarial.generate`` (joint walks, table grazes, sparse low skims, far joint moves,
  near-limit moves, out-of-reach lines, wrist flips) from the ready pose and from random starts around it;
- sampler: the VLA-like sampler's candidates (every family) in env scenes ``0 .. scenes-1``;
- dips: joint segments whose middle grazes the table or the robot within 3 mm of the margin, through
  ``check_joint_path`` (the timed-plan check), where only the swept test decides.

The reference checks the checker's own joint path (``q_path``), so verdicts, reasons, first failing waypoints
and margins must agree exactly (``compare_reports``); separately, the reference's own IK (one waypoint at a
time) is compared with the checker's IK verdict. Writes ``benchmarks/results/reference.md``.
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


def main() -> None:
    import gymnasium as gym

    import envs  # noqa: F401
    from policies.adversarial import dip, generate
    from policies.candidates import Observation
    from policies.vla_sampler import VLALikeSampler
    from reranker.feasibility import FeasibilityChecker, Reason, ReferenceChecker
    from reranker.feasibility.reference import SWEPT_SLACK_M, compare_reports, resolution_cases
    from reranker.robots import load_robot

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generated", type=int, default=1200)
    ap.add_argument("--scenes", type=int, default=25)
    ap.add_argument("--per-scene", type=int, default=16)
    ap.add_argument("--dips", type=int, default=200, help="of each kind (scene, self)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--report", type=Path, default=default_report("reference"),
                    help="Markdown report file (benchmarks/results/reference.md updates the tracked figures)")
    args = ap.parse_args()
    robot = load_robot("panda")
    checker, reference = FeasibilityChecker(robot), ReferenceChecker(robot)
    rng = np.random.default_rng(args.seed)
    t_start = time.perf_counter()
    margin = checker.config.collision_margin_m
    rows = []  # (set, kind, fast report, differences, reference-IK verdict agrees, resolution case)

    def compare(set_name, kinds, X, q0):
        for kind, x, rep in zip(kinds, X, checker.check(X, q0), strict=True):
            ref = reference.check(x, q0, q_path=rep.q_path)
            own = reference.check(x, q0) if set_name == "generated" else None
            ik_same = None if own is None else ((Reason.IK_FAILED in own.reasons) == (Reason.IK_FAILED in rep.reasons))
            rows.append((set_name, kind, rep, compare_reports(rep, ref, margin=margin), ik_same,
                         resolution_cases(rep, ref)))

    batch = 14
    for b in range(int(np.ceil(args.generated / batch))):
        q0 = robot.q_start if b % 2 == 0 else np.clip(robot.q_start + rng.normal(0.0, 0.3, robot.nq),
                                                      robot.q_lower + 0.05, robot.q_upper - 0.05)
        pairs = generate(robot, q0, min(batch, args.generated - b * batch), rng)
        compare("generated", [k for k, _ in pairs], [x for _, x in pairs], q0)
    env = gym.make("TabletopPanda-v0").unwrapped
    sampler = VLALikeSampler()
    for seed in range(args.scenes):
        env.reset(seed=seed)
        cands = sampler.sample(Observation.from_env(env), args.per_scene, np.random.default_rng([args.seed, seed]))
        compare("sampler", [c.family for c in cands], [c.trajectory for c in cands], env.joint_positions())
    env.close()
    dips = []  # (kind, fast PathReport, reference PathReport, depth below the margin of a contact the checker passed)
    for which in ("scene", "self"):
        for _ in range(args.dips):
            Q = dip(robot, reference.distances, rng, which)
            fast, ref = checker.check_joint_path(Q), reference.check_joint_path(Q)
            missed = [margin - ref.inside[r][1] for r in ref.reason_samples if r not in fast.reason_samples]
            dips.append((which, fast, ref, compare_reports(fast, ref, margin=margin), max(missed, default=0.0)))
    minutes = (time.perf_counter() - t_start) / 60

    lines = ["# Batched feasibility checker vs the independent reference", "",
             f"Command: `.venv/bin/python benchmarks/bench_reference.py --generated {args.generated} "
             f"--scenes {args.scenes} --per-scene {args.per_scene} --dips {args.dips} --seed {args.seed} --report "
             f"{args.report}`  ",
             f"Machine: {cpu_name()}, {os.cpu_count()} cores, no GPU, Python {platform.python_version()}; "
             f"{minutes:.1f} min (the reference samples every segment every 1 mrad and asks coal for every pair).", "",
             "The reference (`reranker/feasibility/reference.py`) shares no code with the checker beyond the robot "
             "model; it checks the checker's own joint path, so everything must agree: verdict, reasons, first "
             "waypoint of each reason, collision distance (1e-5 m), joint-limit distance (1e-9 rad), manipulability "
             "(1e-6 relative), and its Ruckig duration inside the checker's bounds. The one allowed difference is the "
             "checker's resolution: it decides a segment on configurations 1 cm of robot motion apart, so it may pass "
             f"over a contact inside a segment shallower than {1e3 * SWEPT_SLACK_M:.1f} mm below the "
             f"{1e3 * margin:.0f} mm margin (counted as *resolution*; the reference reports every one).", "",
             "| set | kind | candidates | infeasible | disagree | resolution |", "|---|---|---|---|---|---|"]
    by = Counter((r[0], r[1]) for r in rows)
    for (set_name, kind), n in sorted(by.items()):
        sel = [r for r in rows if r[0] == set_name and r[1] == kind]
        lines.append(f"| {set_name} | {kind} | {n} | {sum(not r[2].feasible for r in sel)} | "
                     f"{sum(bool(r[3]) for r in sel)} | {sum(r[5] for r in sel)} |")
    n_dis = sum(bool(r[3]) for r in rows)
    lines.append(f"| **all** | | **{len(rows)}** | {sum(not r[2].feasible for r in rows)} | **{n_dis}** | "
                 f"{sum(r[5] for r in rows)} |")
    reasons = Counter(x.value for r in rows for x in r[2].reasons)
    lines += ["", "Reasons among them (checker): " + ", ".join(f"{k} {v}" for k, v in reasons.most_common()) + ".", ""]
    for r in [r for r in rows if r[3]][:10]:
        lines.append(f"- {r[0]} {r[1]}: " + "; ".join(r[3]))
    ik = [r[4] for r in rows if r[4] is not None]
    lines += [f"The reference's own IK (one waypoint at a time, Pinocchio's `log6`) reaches the same IK verdict as "
              f"the checker's on {sum(ik)} of {len(ik)} generated candidates.", "",
              "| timed-plan check (`check_joint_path`) on dips | segments | colliding (reference) | disagree | "
              "passed by the checker (resolution) | deepest of those [mm] |", "|---|---|---|---|---|---|"]
    for which in ("scene", "self"):
        sel = [d for d in dips if d[0] == which]
        lines.append(f"| {which} | {len(sel)} | {sum(not d[2].feasible for d in sel)} | {sum(bool(d[3]) for d in sel)} "
                     f"| {sum(d[4] > 0 for d in sel)} | {1e3 * max((d[4] for d in sel), default=0.0):.3f} |")
    write_report(args.report, "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
