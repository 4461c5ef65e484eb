"""Every plan the decision's timing stage returns is safe: the property test of tests/test_safety.py at scale.

    .venv/bin/python benchmarks/bench_plan_safety.py --scenes 200 --generated 2000 --corners 150 \\
        --report benchmarks/results/plan_safety.md

Candidates: the VLA-like sampler's (16 per env scene, seeds ``0 .. scenes-1``), the adversarial generator's
(``policies.adversarial.generate``: joint walks, table grazes, low skims, far moves, near-limit moves,
out-of-reach lines, wrist flips; from the ready pose and random starts around it) and joint-space walks just
above the table (``corners``). For every candidate the checker accepts, the timing stage
(``reranker.decision.checked_plan``) returns a plan or drops the candidate; every returned plan is judged by
``plan_violations`` (first principles: coal distances of every pair at every sample, limits recomputed from the
robot config, the deviation from the checked path). For comparison it also reports how often the *blended*
plan alone (the timing before this check) would have come within the margin or below the table. In each batch
``Reranker.select`` decides with ``AdversarialScorer`` (infeasible candidates ranked first); the winners of
the first ``--execute`` scenes are executed in MuJoCo and their measured joint velocities compared with the limits.
Writes ``benchmarks/results/plan_safety.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from reranker.reports import default_report, write_report

FREE_LAG_M = 0.01  # [m] a TCP further than this from its command is held back by a contact (free motion: < 5 mm)


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").is_file() else []:
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def velocity_overshoot(robot, scales=(1.0, 0.85), moves=((0, 2.0), (1, 0.9), (2, 2.0), (3, 1.2), (4, 2.0), (5, 1.5),
                                                          (6, 2.0))) -> list[tuple[int, list[float]]]:
    """Per joint: the largest measured |qd| / v_max in MuJoCo (after every control step) of a long single-joint
    move timed at each velocity scale (the plan cruises at ``scale * v_max``)."""
    import gymnasium as gym

    from envs.tabletop.scene import ARM_JOINTS
    from reranker.executor import Executor, ExecutorConfig

    env = gym.make("TabletopPanda-v0").unwrapped
    rows = []
    for joint, dq in moves:
        peaks = []
        for scale in scales:
            env.reset(seed=0)
            dof = np.array([env.model.joint(n).dofadr[0] for n in ARM_JOINTS])
            q0 = env.joint_positions()
            q1 = q0.copy()
            q1[joint] = np.clip(q1[joint] + dq, robot.q_lower[joint] + 0.05, robot.q_upper[joint] - 0.05)
            q_path = np.stack([0.5 * (q0 + q1), q1])
            x = np.column_stack([[robot.fk_xyzquat(q) for q in q_path], np.zeros(2)])
            plan, _ = Executor(robot, ExecutorConfig(velocity_scale=scale)).plan(x, q0, q_path=q_path)
            peak = 0.0
            for q, g in zip(plan.q[1:], plan.gripper[1:], strict=True):
                env.apply_action(np.append(q, g))
                peak = max(peak, float(abs(env.data.qvel[dof[joint]]) / robot.v_max[joint]))
            peaks.append(peak)
        rows.append((joint, peaks))
    env.close()
    return rows


def main() -> None:
    import gymnasium as gym

    import envs  # noqa: F401
    from envs.tabletop.scene import ARM_JOINTS
    from policies.adversarial import AdversarialScorer, corners, generate
    from policies.candidates import Observation
    from policies.vla_sampler import VLALikeSampler
    from reranker.decision import Reranker, SelectConfig, checked_plan
    from reranker.executor import Executor
    from reranker.feasibility import FeasibilityChecker, ReferenceChecker
    from reranker.feasibility.reference import plan_violations
    from reranker.robots import load_robot
    from reranker.timing import JointLimits

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=200)
    ap.add_argument("--generated", type=int, default=2000)
    ap.add_argument("--corners", type=int, default=150)
    ap.add_argument("--execute", type=int, default=60, help="execute the winners of this many scenes in MuJoCo")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--report", type=Path, default=default_report("plan_safety"),
                    help="Markdown report file (benchmarks/results/plan_safety.md updates the tracked figures)")
    args = ap.parse_args()
    robot = load_robot("panda")
    checker, executor, reference = FeasibilityChecker(robot), Executor(robot), ReferenceChecker(robot)
    cfg = executor.config
    limits = JointLimits(robot.v_max * cfg.velocity_scale, robot.a_max * cfg.acceleration_scale,
                         robot.j_max * cfg.jerk_scale)
    margin = checker.config.collision_margin_m
    select_cfg = SelectConfig(threshold=0.0, abstain=False, consensus_weight=0.0, concurrent=False)
    stats = {k: 0 for k in ("candidates", "feasible", "plans", "retimed", "dropped", "violations", "blended_margin",
                            "blended_table", "decisions", "rejected_on_top", "winners", "winner_violations")}
    worst = {"deviation": 0.0, "velocity": 0.0, "free": 0.0, "blended_low": np.inf}
    check_ms, outcomes, failures = [], {}, []
    t_start = time.perf_counter()

    def blended_closest(plan) -> float:
        return min(min(float(d.min(initial=np.inf)) for d in reference.distances(q)) for q in plan.q)

    def run_batch(X, q0, image, text, env=None):
        stats["candidates"] += len(X)
        for x, rep in zip(X, checker.check(X, q0), strict=True):
            if not rep.feasible:
                continue
            stats["feasible"] += 1
            blended, _ = executor.plan(x, q0, q_path=rep.q_path)
            if blended is not None:
                low = blended_closest(blended)
                stats["blended_margin"] += low < margin
                stats["blended_table"] += low < 0.0
                worst["blended_low"] = min(worst["blended_low"], low)
                t = time.perf_counter()
                checker.check_joint_path(blended.q)
                check_ms.append(1e3 * (time.perf_counter() - t))
            plan, retimed, why = checked_plan(executor, checker, x, q0, rep)
            if plan is None:
                stats["dropped"] += 1
                failures.append(f"dropped: {why}")
                continue
            stats["plans"] += 1
            stats["retimed"] += retimed
            bad = plan_violations(plan, q0, rep.q_path, reference, limits, cfg.control_dt,
                                  1e-6 if retimed else cfg.max_deviation_rad)
            stats["violations"] += bool(bad)
            failures.extend(bad)
        res = Reranker(AdversarialScorer(robot, q0), robot=robot, config=select_cfg).select(image, text, X, q_start=q0)
        stats["decisions"] += 1
        p = np.array([s.p_aligned for s in res.scores])
        stats["rejected_on_top"] += not res.scores[int(np.argmax(p))].feasible
        if res.index is None:
            return
        stats["winners"] += 1
        stats["winner_violations"] += (not res.scores[res.index].feasible) or bool(plan_violations(
            res.plan, q0, res.feasibility[res.index].q_path, reference, limits, cfg.control_dt,
            1e-6 if res.retimed else cfg.max_deviation_rad))
        if env is not None:  # measured joint velocities in MuJoCo, and how far the hand is from its command
            dof = np.array([env.model.joint(n).dofadr[0] for n in ARM_JOINTS])
            for q, qd_cmd, g in zip(res.plan.q[1:], res.plan.qd[1:], res.plan.gripper[1:], strict=True):
                env.apply_action(np.append(q, g))
                ratio = np.abs(env.data.qvel[dof]) / robot.v_max
                lag = float(np.linalg.norm(robot.fk(env.joint_positions()).translation - robot.fk(q).translation))
                j = int(np.argmax(ratio))
                if ratio[j] > worst["velocity"]:
                    worst.update(velocity=float(ratio[j]), joint=j, commanded=float(abs(qd_cmd[j]) / robot.v_max[j]),
                                 lag=lag)
                if lag < FREE_LAG_M:
                    worst["free"] = max(worst["free"], float(ratio[j]))
            out = env.outcome().failure_reason.value
            outcomes[out] = outcomes.get(out, 0) + 1

    env = gym.make("TabletopPanda-v0").unwrapped
    sampler = VLALikeSampler()
    for seed in range(args.scenes):
        obs, info = env.reset(seed=seed)
        cands = sampler.sample(Observation.from_env(env, obs["pixels"]), 16, np.random.default_rng([args.seed, seed]))
        run_batch([c.trajectory for c in cands], env.joint_positions(), obs["pixels"], info["task"],
                  env if seed < args.execute else None)
    env.close()
    rng = np.random.default_rng(args.seed)
    image = np.zeros((32, 32, 3), np.uint8)
    for b in range(int(np.ceil(args.generated / 14))):
        q0 = robot.q_start if b % 2 == 0 else np.clip(robot.q_start + rng.normal(0.0, 0.3, robot.nq),
                                                      robot.q_lower + 0.05, robot.q_upper - 0.05)
        run_batch([x for _, x in generate(robot, q0, min(14, args.generated - 14 * b), rng)], q0, image, "pick it up")
    for _ in range(args.corners):
        q0, x = corners(robot, reference.distances, rng)
        run_batch([x], q0, image, "wipe the table")
    minutes = (time.perf_counter() - t_start) / 60

    s = stats
    lines = ["# The executed plan is the checked plan", "",
             f"Command: `.venv/bin/python benchmarks/bench_plan_safety.py --scenes {args.scenes} "
             f"--generated {args.generated} --corners {args.corners} --execute {args.execute} --seed {args.seed} "
             f"--report {args.report}`  ",
             f"Machine: {cpu_name()}, {os.cpu_count()} cores, no GPU, Python {platform.python_version()}; "
             f"{minutes:.1f} min (other jobs shared the cores).", "",
             f"{s['candidates']} candidates ({16 * args.scenes} from the VLA-like sampler in {args.scenes} scenes, "
             f"{args.generated} generated, {args.corners} walks over the table); {s['feasible']} accepted by the "
             "checker.",
             "", "| | count |", "|---|---|",
             f"| blended plan (the timing alone) within the {1e3 * margin:.0f} mm margin at a sample | "
             f"{s['blended_margin']} (closest {1e3 * worst['blended_low']:.2f} mm) |",
             f"| blended plan below the table or in self-contact (distance < 0) | {s['blended_table']} |",
             f"| plans returned by the timing stage | {s['plans']} |",
             f"| of which retimed from rest at every waypoint (blended plan failed its check) | {s['retimed']} |",
             f"| candidates dropped by the timing stage | {s['dropped']} |",
             f"| **returned plans with any violation** (a sample within the margin, outside a position, velocity, "
             f"acceleration or jerk limit, or off the checked path) | **{s['violations']}** |",
             f"| decisions with the adversarial scorer / its favourite rejected by the filter | {s['decisions']} / "
             f"{s['rejected_on_top']} |",
             f"| winners / winners infeasible or with a violation | {s['winners']} / **{s['winner_violations']}** |",
             f"| measured joint velocity in MuJoCo, winners of {min(args.execute, args.scenes)} scenes: largest "
             f"fraction of the limit while the hand follows its command (TCP within {1e3 * FREE_LAG_M:.0f} mm) | "
             f"{worst['free']:.3f} |",
             f"| ... largest at any sample | {worst['velocity']:.3f} (joint {worst.get('joint', -1) + 1}, commanded "
             f"{worst.get('commanded', float('nan')):.2f} of its limit there, TCP "
             f"{1e3 * worst.get('lag', float('nan')):.0f} "
             "mm from its command) |", "",
             f"Checking a blended plan's samples (`check_joint_path`, {len(check_ms)} plans): median "
             f"{np.median(check_ms):.1f} ms, 95th percentile {np.percentile(check_ms, 95):.1f} ms.",
             "", "Outcomes of the executed winners (`none`: success): "
             + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())) + "."]
    if failures:
        lines += ["", "First problems:"] + [f"- {f}" for f in failures[:10]]
    lines += ["", "## Joint velocities measured in MuJoCo at two velocity scales", "",
              "A long single-joint move (from the ready pose), timed by `Executor.plan` with `ExecutorConfig("
              "velocity_scale=s)` (it cruises at s v_max), executed by the env's PD servos; the largest measured "
              "|qd| / v_max after a control step:", "", "| joint | s = 1.0 | s = 0.85 (the default) |", "|---|---|---|"]
    for joint, peaks in velocity_overshoot(robot):
        lines.append(f"| {joint + 1} | {peaks[0]:.3f} | {peaks[1]:.3f} |")
    write_report(args.report, "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
