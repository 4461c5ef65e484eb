"""Time per decision, by stage (issue 6): ``reranker.Reranker.select`` on N candidates of T waypoints.

    .venv/bin/python benchmarks/bench_decision.py [--checkpoint DIR] [--repeats 10]

Inputs are real: a seeded ``TabletopPanda-v0`` scene, its egocentric image and instruction, and N
candidates from the VLA-like sampler (its default failure rates), each resampled to exactly T waypoints
(``reranker.trajectory.resample``). A decision = feasibility (Pinocchio + coal) + scoring (PMAP) +
Ruckig timing of the winner; candidate sampling is timed separately and excluded, as the issue's
target states. Reported: median over ``--repeats`` decisions (after one warm-up) with the scorer on a
second thread while the checker runs (``SelectConfig.concurrent``, the default) and one after the
other; execution of the winner in MuJoCo (simulated, with no rendering) is measured once per N.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "decision.md"
TARGET_S = 0.100  # N = 64, T = 64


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


def main() -> None:
    from reranker.select import DEFAULT_CHECKPOINT, Reranker, SelectConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--T", type=int, default=64)
    ap.add_argument("--ns", default="1,4,16,64")
    ap.add_argument("--seed", type=int, default=1_000_003)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()
    rr = Reranker.from_pretrained(args.checkpoint)
    rows = []
    for N in [int(n) for n in args.ns.split(",")]:
        env, image, text, cands, t_sample = scene(args.seed, N, args.T)
        q0 = env.joint_positions()
        res = {}
        for mode in ("process", "thread", "serial"):
            rr.config = SelectConfig(temperature=rr.config.temperature, abstain=False, concurrent=mode == "thread",
                                     scorer_process=mode == "process")
            rr.select(image, text, cands, q_start=q0)  # warm-up
            runs = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                r = rr.select(image, text, cands, q_start=q0)
                runs.append({**r.timings, "decision": time.perf_counter() - t0})
            res[mode] = {k: float(np.median([x.get(k, 0.0) for x in runs])) for k in runs[0]}
        t0 = time.perf_counter()
        rep = rr.executor.execute(env, r.trajectory, q_path=r.feasibility[r.index].q_path) if r.index is not None else None
        t_exec = time.perf_counter() - t0
        p, c, s = res["process"], res["thread"], res["serial"]
        rows.append((N, t_sample, p["feasibility"], p["scoring"], p["timing"], p["decision"], c["decision"],
                     s["decision"], t_exec, None if rep is None else rep.success, r.n_infeasible))
        print(f"N={N}: decision {1e3 * p['decision']:.1f} ms scorer process / {1e3 * c['decision']:.1f} ms scorer "
              f"thread / {1e3 * s['decision']:.1f} ms serial")
    rr.close()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    lines = ["# Time per decision", "",
             f"`.venv/bin/python benchmarks/bench_decision.py --repeats {args.repeats} --T {args.T} --ns {args.ns}` "
             f"(commit {commit}; checkpoint `{Path(args.checkpoint).name}`; scene seed {args.seed}).",
             f"Machine: {machine()}; load average {os.getloadavg()[0]:.1f} at the end of the run.", "",
             "Median wall times [ms] over the repeats. *Decision* = feasibility + scoring + Ruckig timing of the winner "
             "(sampling excluded), in three modes: the scorer in a worker process while the checker runs "
             "(`SelectConfig(scorer_process=True)`; the stage columns are this mode's, scoring = the worker's own "
             "time), on a second thread (`concurrent=True`, the default: it shares the interpreter lock with the "
             "checker), and one after the other. Execution = simulating the winner in MuJoCo (no rendering), once.", "",
             "| N | T | sampling | feasibility | scoring | timing | decision (scorer process) | decision (scorer thread) "
             "| decision (serial) | execution | infeasible | winner succeeded |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for N, ts, tf, tsc, tt, tdp, tdc, tds, te, ok, ninf in rows:
        lines.append(f"| {N} | {args.T} | {1e3 * ts:.0f} | {1e3 * tf:.1f} | {1e3 * tsc:.1f} | {1e3 * tt:.1f} | "
                     f"**{1e3 * tdp:.1f}** | {1e3 * tdc:.1f} | {1e3 * tds:.1f} | {1e3 * te:.0f} | {ninf} | {ok} |")
    big = [r for r in rows if r[0] == 64]
    if big:
        lines += ["", f"Target: a decision at N = 64, T = 64 under {1e3 * TARGET_S:.0f} ms: "
                      f"{'met' if big[0][5] < TARGET_S else 'not met'} with the scorer process ({1e3 * big[0][5]:.1f} "
                      f"ms), {'met' if big[0][6] < TARGET_S else 'not met'} with the scorer thread "
                      f"({1e3 * big[0][6]:.1f} ms)."]
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
