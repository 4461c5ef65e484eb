"""Physics settings check: execute the same VLA-like candidates under two MuJoCo settings (timestep, and
whether resting objects sleep) and compare the labels -> ``benchmarks/results/physics_timestep.md``,
``benchmarks/results/physics_sleep.md``.

The env runs 5 substeps of 4 ms per 50 Hz control step (``envs/tabletop/scene.py: PHYSICS_TIMESTEP``) with
sleeping objects (``PHYSICS_SLEEP``); this script is the evidence that they give the same outcomes as 2 ms
without sleeping: per scene, the same candidates (same seeds) are executed from the same reset in an env of
each setting, and the success labels compared.

Run: ``.venv/bin/python benchmarks/bench_physics_timestep.py --timesteps 0.002 0.004 --sleep 0 0``
(timestep), ``--timesteps 0.004 0.004 --sleep 0 1 --report benchmarks/results/physics_sleep.md`` (sleep).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections import Counter

import numpy as np

from reranker.reports import default_report, write_report


def run(physics_dt: float, sleep: bool, scenes: range, n: int) -> tuple[list[int], list[str], float]:
    from envs.tabletop.env import TabletopEnv
    from policies.candidates import Observation
    from policies.vla_sampler import SamplerConfig, VLALikeSampler
    from reranker.executor import Executor

    env, ex, sampler = (TabletopEnv(physics_dt=physics_dt, physics_sleep=sleep), Executor("panda"),
                        VLALikeSampler(SamplerConfig()))
    labels, families, t_exec = [], [], 0.0
    for seed in scenes:
        obs, _ = env.reset(seed=seed)
        o = Observation.from_env(env, obs["pixels"])
        saved = env.save_state()
        for c in sampler.sample(o, n, np.random.default_rng([seed, 7])):
            env.restore_state(saved)
            t = time.perf_counter()
            labels.append(int(ex.execute(env, c.trajectory).success))
            t_exec += time.perf_counter() - t
            families.append(c.family)
    env.close()
    return labels, families, t_exec / max(len(labels), 1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--candidates", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0, help="first scene seed")
    ap.add_argument("--timesteps", type=float, nargs=2, default=(0.002, 0.004), metavar=("REFERENCE", "USED"))
    ap.add_argument("--sleep", type=int, nargs=2, default=(0, 0), choices=(0, 1), metavar=("REFERENCE", "USED"),
                    help="1: resting objects sleep (MuJoCo's mjENBL_SLEEP)")
    ap.add_argument("--report", default=str(default_report("physics_timestep")),
                    help="Markdown report file (benchmarks/results/physics_timestep.md updates the tracked figures)")
    args = ap.parse_args(argv)
    scenes = range(args.seed, args.seed + args.scenes)
    ref, used = args.timesteps
    s_ref, s_used = (bool(v) for v in args.sleep)
    a, fam, t_a = run(ref, s_ref, scenes, args.candidates)
    b, _, t_b = run(used, s_used, scenes, args.candidates)
    name = [f"{1e3 * dt:g} ms{', sleeping objects' if sl else ''}" for dt, sl in ((ref, s_ref), (used, s_used))]
    a, b = np.array(a), np.array(b)
    flips = Counter((fam[i], f"{a[i]} -> {b[i]}") for i in np.flatnonzero(a != b))
    lines = ["# Physics settings: labels under two MuJoCo settings", "",
             f"Command: `.venv/bin/python benchmarks/bench_physics_timestep.py --scenes {args.scenes} "
             f"--candidates {args.candidates} --seed {args.seed} --timesteps {ref:g} {used:g} "
             f"--sleep {args.sleep[0]} {args.sleep[1]} --report {args.report}`",
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
             f"load average {os.getloadavg()[0]:.1f} at the end", "",
             f"{len(a)} executions of VLA-like candidates (default failure rates) in {args.scenes} scenes (seeds "
             f"{scenes.start}-{scenes.stop - 1}), each from the same reset under both settings.", "",
             "| physics | success rate | execution time per candidate |", "|---|---|---|",
             f"| {name[0]} | {100 * a.mean():.1f}% | {1e3 * t_a:.0f} ms |",
             f"| {name[1]} | {100 * b.mean():.1f}% | {1e3 * t_b:.0f} ms |", "",
             f"Label agreement: **{100 * (a == b).mean():.1f}%** ({int((a != b).sum())} of {len(a)} differ: "
             f"{int(((a == 0) & (b == 1)).sum())} fail -> succeed, {int(((a == 1) & (b == 0)).sum())} succeed -> "
             "fail).", ""]
    if flips:
        lines += ["| candidate family | change | count |", "|---|---|---|"]
        lines += [f"| {f} | {c} | {k} |" for (f, c), k in sorted(flips.items())]
    print("\n".join(lines))
    report = write_report(args.report, "\n".join(lines) + "\n")
    print(f"wrote {report}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
