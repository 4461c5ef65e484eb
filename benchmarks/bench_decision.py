"""Time per decision, by stage: ``reranker.Reranker.select`` on N candidates of T waypoints.

    .venv/bin/python benchmarks/bench_decision.py [--scorer DIR] [--repeats 10] \\
        [--report benchmarks/results/decision.md]

Inputs are real: a seeded ``TabletopPanda-v0`` scene, its egocentric image and instruction, and N
candidates from the VLA-like sampler (its default failure rates), each resampled to exactly T waypoints
(``reranker.trajectory.resample``). A decision = feasibility (Pinocchio + coal) + scoring (PMAP) +
Ruckig timing of the winner; candidate sampling is timed separately and excluded, as the issue's
target states. Reported: per scene the median over ``--repeats`` decisions (after one warm-up), then the
median and the worst over ``--scenes`` scenes, with the scorer on a second thread while the checker runs
(``SelectConfig.concurrent``, the default), in a worker process and one after the other, every candidate checked
(``check="all"``, the default) or lazily in rank order (``check="ranked"``); execution of the winner in MuJoCo
(simulated, with no rendering) is measured once per N.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

TARGETS_S = {64: (0.030, 0.040), 16: (0.015, None)}  # issue 18, T = 64: (median over scenes, worst scene)


def machine() -> str:
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor() or "unknown CPU"
    return f"{cpu}, {os.cpu_count()} cores, torch threads {__import__('torch').get_num_threads()}"


def scene(seed: int, N: int, T: int):
    import gymnasium as gym

    import envs  # noqa: F401
    from policies.candidates import Observation
    from policies.vla_sampler import VLALikeSampler
    from reranker.trajectory import resample

    env = gym.make("TabletopPanda-PickPlace-v0").unwrapped
    env.reset(seed=seed)
    image = env.egocentric_image()
    obs = Observation.from_env(env, image)
    t0 = time.perf_counter()
    cands = VLALikeSampler().sample(obs, N, np.random.default_rng(seed))
    t_sample = time.perf_counter() - t0
    return env, image, env.current_task.instruction, [resample(c.trajectory, T) for c in cands], t_sample


def floor_ms(rr, image, text, cands, q0) -> tuple[float, float, float]:
    """The arithmetic floors of one decision [ms]: Pinocchio frame FK + Jacobian once per waypoint of every
    candidate (``reranker.feasibility.bench.floor_time``), the scorer's FLOPs at the float32 GEMM rate measured
    now, and that rate [GFLOP/s]."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from reranker.feasibility.bench import floor_time
    from reranker.scorer.bench import matmul_rate
    from reranker.scorer.data import pad_trajectories
    from reranker.trajectory import as_batch

    reports = rr.checker.check(cands, q0)
    Q = [r.q_path for r in reports if r.q_path is not None and len(r.q_path)]
    t_fk = floor_time(rr.checker.robot, np.concatenate(Q), 3) if Q else float("nan")
    scorer = rr.scorer
    ctx = scorer.context(rr._resize(image), text)
    x, lengths = pad_trajectories(as_batch(cands))
    with torch.inference_mode(), FlopCounterMode(display=False) as fc:
        scorer.model.score_candidates(ctx, x, lengths)
    rate = matmul_rate()
    return 1e3 * t_fk, fc.get_total_flops() / (rate * 1e9) * 1e3, rate


def main() -> None:
    from reranker.decision import DEFAULT_CHECKPOINT, Reranker, SelectConfig
    from reranker.reports import default_report, write_report

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--scorer", default=str(DEFAULT_CHECKPOINT), help="scorer checkpoint folder")
    ap.add_argument("--repeats", type=int, default=10, help="timed decisions per scene and N")
    ap.add_argument("--T", type=int, default=64, help="waypoints per candidate (resampled)")
    ap.add_argument("--ns", default="1,4,16,64", help="comma-separated candidate counts N")
    ap.add_argument("--seed", type=int, default=1_000_003, help="first scene seed")
    ap.add_argument("--scenes", type=int, default=5, help="scenes per N (seeds --seed, --seed + 1, ...)")
    ap.add_argument("--report", type=Path, default=default_report("decision"),
                    help="Markdown report file (benchmarks/results/decision.md updates the tracked figures)")
    args = ap.parse_args()
    load_start = os.getloadavg()
    rr = Reranker.from_pretrained(args.scorer)
    # (mode, label, SelectConfig fields): the default (the scorer on a thread, every candidate checked), the scorer in
    # a worker process, one after the other, and the checker lazily in rank order (SelectConfig.check="ranked")
    modes = (("thread", "scorer thread, check all (the default)", {}),
             ("process", "scorer process, check all", {"scorer_process": True}),
             ("serial", "serial, check all", {"concurrent": False}),
             ("ranked", "scorer thread, check ranked", {"check": "ranked"}),
             ("ranked_process", "scorer process, check ranked", {"scorer_process": True, "check": "ranked"}))
    rows, floors = [], {}
    for N in [int(n) for n in args.ns.split(",")]:
        per_scene = []  # per scene: {mode: median timings}, sampling time, execution time, success, {mode: result}
        for k in range(args.scenes):
            env, image, text, cands, t_sample = scene(args.seed + k, N, args.T)
            q0 = env.joint_positions()
            if k == 0:
                floors[N] = floor_ms(rr, image, text, cands, q0)
            res, last = {}, {}
            for mode, _, fields in modes:
                rr.config = SelectConfig(temperature=rr.config.temperature, abstain=False, **fields)
                rr.select(image, text, cands, q_start=q0)  # warm-up
                runs = []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    r = rr.select(image, text, cands, q_start=q0)
                    runs.append({**r.timings, "decision": time.perf_counter() - t0})
                res[mode] = {key: float(np.median([x.get(key, 0.0) for x in runs])) for key in runs[0]}
                last[mode] = r
            t_exec, ok = float("nan"), None
            r = last["thread"]
            if k == 0 and r.index is not None:
                t0 = time.perf_counter()
                ok = rr.executor.execute(env, r.trajectory, q_path=r.feasibility[r.index].q_path).success
                t_exec = time.perf_counter() - t0
            per_scene.append((res, t_sample, t_exec, ok, last))
        med = {m: {key: float(np.median([sc[0][m].get(key, 0.0) for sc in per_scene])) for key in per_scene[0][0][m]}
               for m, _, _ in modes}
        worst = {m: max(sc[0][m]["decision"] for sc in per_scene) for m, _, _ in modes}
        checked = {m: float(np.median([N - sc[4][m].n_unchecked for sc in per_scene])) for m, _, _ in modes}
        same = sum(sc[4]["ranked"].index == sc[4]["thread"].index for sc in per_scene)
        rows.append((N, float(np.median([sc[1] for sc in per_scene])), med, worst, per_scene[0][2], per_scene[0][3],
                     int(np.median([sc[4]["thread"].n_infeasible for sc in per_scene])), checked, same))
        print(f"N={N}: " + ", ".join(f"{m} {1e3 * med[m]['decision']:.1f} ms (worst {1e3 * worst[m]:.1f})"
                                     for m, _, _ in modes) + f"; the same winner ranked/all in {same} scenes")
    rr.close()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    seeds = f"{args.seed}" + (f"-{args.seed + args.scenes - 1}" if args.scenes > 1 else "")
    lines = ["# Time per decision", "",
             f"`.venv/bin/python benchmarks/bench_decision.py --repeats {args.repeats} --T {args.T} --ns {args.ns} "
             f"--scenes {args.scenes}` (commit {commit}; checkpoint `{args.scorer}`; scene seeds {seeds}).",
             f"Machine: {machine()}; scorer backend `{rr.scorer.backend}`; load average (1, 5, 15 min) "
             + ", ".join(f"{x:.2f}" for x in load_start) + " at the start, "
             + ", ".join(f"{x:.2f}" for x in os.getloadavg()) + " at the end of the run.", "",
             "Wall times [ms]: the median over the repeats in each scene, then the median over the scenes (the worst "
             "scene in brackets). *Decision* = feasibility + scoring + consensus + Ruckig timing of the winner and the "
             "check of its timed samples (sampling excluded), with the scorer on a second thread while the checker "
             "runs (`SelectConfig(concurrent=True)`, the default), in a worker process (`scorer_process=True`; "
             "scoring = the worker's own time) or one after the other, and with every candidate checked "
             "(`check=\"all\"`, the default) or lazily in rank order (`check=\"ranked\"`: the checker stops at the "
             "best-ranked feasible candidate, taking a first batch in the consensus term's order while the scorer "
             "runs). Stage columns: the seconds spent checking, scoring and timing (they overlap "
             "with the scorer on a thread or in a process). Execution = simulating the default's winner of the "
             "first scene in MuJoCo (no rendering), once.", "",
             "| N | T | mode | feasibility | scoring | timing | **decision** (worst scene) | checked of N | "
             "sampling | execution | infeasible | winner succeeded |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for N, ts, med, worst, te, ok, ninf, checked, _ in rows:
        for m, label, _ in modes:
            x = med[m]
            lines.append(f"| {N} | {args.T} | {label} | {1e3 * x['feasibility']:.1f} | {1e3 * x['scoring']:.1f} | "
                         f"{1e3 * x['timing']:.1f} | **{1e3 * x['decision']:.1f}** ({1e3 * worst[m]:.1f}) | "
                         f"{checked[m]:.0f} | {1e3 * ts:.0f} | {1e3 * te:.0f} | {ninf} | {ok} |")
    lines += ["", "The same winner with `check=\"ranked\"` as with the default (scorer thread): "
              + ", ".join(f"{same} of {args.scenes} scenes at N = {N}" for N, *_, same in rows)
              + " (the consensus density is over all candidates there, over the feasible ones in the default)."]
    lines += ["", "Floors (first scene of each N, measured in this run): Pinocchio frame FK + Jacobian once per "
              "waypoint of every candidate; the scorer's FLOPs at the float32 1024^3 GEMM rate.", "",
              "| N | FK + Jacobian floor [ms] | scorer floor [ms] | GEMM rate [GFLOP/s] |", "|---|---:|---:|---:|"]
    lines += [f"| {N} | {fk:.1f} | {sc:.1f} | {rate:.1f} |" for N, (fk, sc, rate) in floors.items()]
    for N, (t_med, t_worst) in TARGETS_S.items():
        row = [r for r in rows if r[0] == N]
        if not row:
            continue
        _, _, med, worst, *_ = row[0]
        verdict = []
        for m, label, _ in modes:
            d, w = med[m]["decision"], worst[m]
            ok = d <= t_med and (t_worst is None or w <= t_worst)
            verdict.append(f"{'met' if ok else 'not met'} with the {label} ({1e3 * d:.1f} ms median, {1e3 * w:.1f} ms "
                           "in the worst scene)")
        goal = f"median <= {1e3 * t_med:.0f} ms" + ("" if t_worst is None else f", worst <= {1e3 * t_worst:.0f} ms")
        lines += ["", f"Target at N = {N}, T = {args.T} ({goal}): " + "; ".join(verdict) + "."]
    report = write_report(args.report, "\n".join(lines) + "\n")
    print(f"wrote {report}")


if __name__ == "__main__":
    main()
