"""Time per decision, by stage: ``reranker.Reranker.select`` on N candidates of T waypoints.

    .venv/bin/python benchmarks/bench_decision.py [--scorer DIR] [--repeats 10] \\
        [--report benchmarks/results/decision.md]

Inputs are real: a seeded ``TabletopPanda-v0`` scene, its egocentric image and instruction, and N
candidates from the VLA-like sampler (its default failure rates), each resampled to exactly T waypoints
(``reranker.trajectory.resample``). A decision = feasibility (Pinocchio + coal) + scoring (PMAP) +
Ruckig timing of the winner; candidate sampling is timed separately and excluded, as the issue's
target states. Reported: per scene the median over ``--repeats`` decisions (after one warm-up), then the
median and the worst over ``--scenes`` scenes, with the scorer in a worker process, on a second thread
while the checker runs (``SelectConfig.concurrent``, the default), on that thread with the context by eager
PyTorch (as before ``OnnxDecisionGraph``, for comparison in the same run) and one after the other; execution of
the winner in MuJoCo (simulated, with no rendering) is measured once per N.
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
    # "thread_eager": the scorer thread as it was before ``OnnxDecisionGraph`` (the context by eager PyTorch on
    # the scorer thread, the candidates on ONNX Runtime), measured in the same run for the comparison
    modes = ("process", "thread", "thread_eager", "serial")
    decision_graph = rr.scorer._decision
    rows, floors = [], {}
    for N in [int(n) for n in args.ns.split(",")]:
        per_scene = []  # per scene: {mode: median timings}, sampling time, execution time, success, n_infeasible
        for k in range(args.scenes):
            env, image, text, cands, t_sample = scene(args.seed + k, N, args.T)
            q0 = env.joint_positions()
            if k == 0:
                floors[N] = floor_ms(rr, image, text, cands, q0)
            res = {}
            for mode in modes:
                rr.config = SelectConfig(temperature=rr.config.temperature, abstain=False,
                                         concurrent=mode.startswith("thread"), scorer_process=mode == "process")
                rr.scorer._decision = None if mode == "thread_eager" else decision_graph
                rr.select(image, text, cands, q_start=q0)  # warm-up
                runs = []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    r = rr.select(image, text, cands, q_start=q0)
                    runs.append({**r.timings, "decision": time.perf_counter() - t0})
                res[mode] = {key: float(np.median([x.get(key, 0.0) for x in runs])) for key in runs[0]}
            t_exec, ok = float("nan"), None
            if k == 0 and r.index is not None:
                t0 = time.perf_counter()
                ok = rr.executor.execute(env, r.trajectory, q_path=r.feasibility[r.index].q_path).success
                t_exec = time.perf_counter() - t0
            per_scene.append((res, t_sample, t_exec, ok, r.n_infeasible))
        med = {m: {key: float(np.median([sc[0][m].get(key, 0.0) for sc in per_scene])) for key in per_scene[0][0][m]}
               for m in modes}
        worst = {m: max(sc[0][m]["decision"] for sc in per_scene) for m in modes}
        rows.append((N, float(np.median([sc[1] for sc in per_scene])), med, worst, per_scene[0][2], per_scene[0][3],
                     int(np.median([sc[4] for sc in per_scene]))))
        print(f"N={N}: decision {1e3 * med['process']['decision']:.1f} ms scorer process / "
              f"{1e3 * med['thread']['decision']:.1f} ms scorer thread / {1e3 * med['serial']['decision']:.1f} ms "
              f"serial (median of {args.scenes} scenes; worst {1e3 * worst['process']:.1f} / "
              f"{1e3 * worst['thread']:.1f} / {1e3 * worst['serial']:.1f})")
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
             "scene in brackets). *Decision* = feasibility + scoring + Ruckig timing of the winner "
             "(sampling excluded), in four modes: the scorer in a worker process while the checker runs "
             "(`SelectConfig(scorer_process=True)`; the stage columns are this mode's, scoring = the worker's own "
             "time), on a second thread (`concurrent=True`, the default), the same with the context computed by eager "
             "PyTorch on the scorer thread (as before `OnnxDecisionGraph`: the same probabilities), and one after "
             "the other. Execution = "
             "simulating the winner of the first scene in MuJoCo (no rendering), once.", "",
             "| N | T | sampling | feasibility | scoring | timing | decision (scorer process) | decision (scorer "
             "thread) | decision (scorer thread, eager context: before) | decision (serial) | execution | infeasible "
             "| winner succeeded |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for N, ts, med, worst, te, ok, ninf in rows:
        p = med["process"]
        lines.append(f"| {N} | {args.T} | {1e3 * ts:.0f} | {1e3 * p['feasibility']:.1f} | {1e3 * p['scoring']:.1f} | "
                     f"{1e3 * p['timing']:.1f} | **{1e3 * p['decision']:.1f}** ({1e3 * worst['process']:.1f}) | "
                     f"{1e3 * med['thread']['decision']:.1f} ({1e3 * worst['thread']:.1f}) | "
                     f"{1e3 * med['thread_eager']['decision']:.1f} ({1e3 * worst['thread_eager']:.1f}) | "
                     f"{1e3 * med['serial']['decision']:.1f} ({1e3 * worst['serial']:.1f}) | {1e3 * te:.0f} | {ninf} | "
                     f"{ok} |")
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
        for m, label in (("process", "the scorer process"), ("thread", "the scorer thread (the default)")):
            d, w = med[m]["decision"], worst[m]
            ok = d <= t_med and (t_worst is None or w <= t_worst)
            verdict.append(f"{'met' if ok else 'not met'} with {label} ({1e3 * d:.1f} ms median, {1e3 * w:.1f} ms in "
                           "the worst scene)")
        goal = f"median <= {1e3 * t_med:.0f} ms" + ("" if t_worst is None else f", worst <= {1e3 * t_worst:.0f} ms")
        lines += ["", f"Target at N = {N}, T = {args.T} ({goal}): " + "; ".join(verdict) + "."]
    report = write_report(args.report, "\n".join(lines) + "\n")
    print(f"wrote {report}")


if __name__ == "__main__":
    main()
