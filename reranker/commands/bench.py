"""``reranker expert-eval`` and ``reranker env-bench``: the foundation's measured figures.

- ``expert-eval``: success rate of the scripted expert (IK + Ruckig + MuJoCo) on ``--episodes``
  seeded episodes per task family, with the failure reasons and the tracking error.
- ``env-bench``: render time per frame, simulated seconds per wall second, and executor time
  (IK + Ruckig) per trajectory of 64 waypoints.
"""

from __future__ import annotations

import argparse
import collections
import os
import platform
import time
from pathlib import Path

import numpy as np

from reranker.reports import default_report, write_report


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("expert-eval", help="scripted-expert success rate per task family")
    p.add_argument("--episodes", type=int, default=100, help="seeded episodes per task family")
    p.add_argument("--seed", type=int, default=0, help="first seed; a family's episodes use seed .. seed+episodes-1")
    p.add_argument("--report", type=Path, default=default_report("expert"),
                   help="Markdown report file (benchmarks/results/expert.md updates the tracked figures)")
    p.set_defaults(func=expert_eval)
    b = sub.add_parser("env-bench", help="render, physics and executor timings")
    b.add_argument("--repeats", type=int, default=20, help="timed repeats of each measurement (frames, plans)")
    b.add_argument("--report", type=Path, default=default_report("env"),
                   help="Markdown report file (benchmarks/results/env.md updates the tracked figures)")
    b.set_defaults(func=env_bench)


def _machine() -> str:
    try:
        name = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        name = platform.processor() or "unknown CPU"
    load = os.getloadavg()[0]
    return (f"{name}, {os.cpu_count()} cores, Python {platform.python_version()}; load average {load:.1f} "
            f"during the run (above ~1 other jobs shared the cores and inflate times)")


def expert_eval(args: argparse.Namespace) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    import gymnasium as gym
    from tqdm import tqdm

    import envs  # noqa: F401
    from envs.tabletop.tasks import FAMILIES
    from policies.scripted_expert import ScriptedExpert
    from reranker.executor import Executor

    executor, expert = Executor(), ScriptedExpert()
    rows = []
    for family in FAMILIES:
        env = gym.make("TabletopPanda-v0", task_family=family)
        reasons, track, dur = collections.Counter(), [], []
        ok = 0
        for i in tqdm(range(args.episodes), desc=f"expert-eval {family}", unit="episode", leave=False):
            env.reset(seed=args.seed + i)
            r = executor.execute(env, expert.plan(env).data)
            ok += r.success
            reasons[r.failure_reason if not r.success else "success"] += 1
            if r.plan is not None:
                track.append(r.max_tracking_error_ee)
                dur.append(r.duration)
        env.close()
        rows.append((family, ok, args.episodes, dict(reasons), np.median(track), np.max(track), np.mean(dur)))
        print(f"{family:10s} {ok}/{args.episodes} = {100 * ok / args.episodes:.0f}%  {dict(reasons)}  "
              f"tracking median {1000 * np.median(track):.1f} mm, max {1000 * np.max(track):.1f} mm", flush=True)
    lines = [
        "# Scripted expert success rate", "",
        f"Command: `reranker expert-eval --episodes {args.episodes} --seed {args.seed}`  ",
        f"Machine: {_machine()}", "",
        "| family | success | rate | outcomes | TCP tracking error median / max [mm] | mean duration [s] |",
        "|---|---|---|---|---|---|",
    ]
    for fam, ok, n, reasons, med, mx, d in rows:
        lines.append(f"| {fam} | {ok}/{n} | {100 * ok / n:.0f}% | {reasons} | {1000 * med:.1f} / {1000 * mx:.1f} | "
                     f"{d:.2f} |")
    text = "\n".join(lines) + "\n"
    print(f"wrote {write_report(args.report, text)}")
    return 0


def env_bench(args: argparse.Namespace) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    import gymnasium as gym
    import mujoco

    import envs  # noqa: F401
    from policies.scripted_expert import ScriptedExpert
    from reranker.executor import Executor

    env = gym.make("TabletopPanda-v0", task_family="pick_place").unwrapped
    env.reset(seed=0)
    env.egocentric_image(), env.render()  # warm up the renderers
    t = time.perf_counter()
    for _ in range(args.repeats):
        env.egocentric_image()
    ego = (time.perf_counter() - t) / args.repeats
    t = time.perf_counter()
    for _ in range(args.repeats):
        env.render()
    over = (time.perf_counter() - t) / args.repeats
    n_phys = 2000
    t = time.perf_counter()
    for _ in range(n_phys):
        mujoco.mj_step(env.model, env.data)
    phys = n_phys * env.model.opt.timestep / (time.perf_counter() - t)
    env.reset(seed=0)
    hold = np.append(env.joint_positions(), 0.0)
    n_ctrl = 250
    t = time.perf_counter()
    for _ in range(n_ctrl):
        env.apply_action(hold)
    ctrl = n_ctrl * env.control_dt / (time.perf_counter() - t)
    env.reset(seed=0)
    t = time.perf_counter()
    env.apply_actions(np.tile(hold, (n_ctrl, 1)))
    batch = n_ctrl * env.control_dt / (time.perf_counter() - t)
    # Executor: IK + Ruckig of 64-waypoint expert plans.
    executor, expert = Executor(), ScriptedExpert(spacing=0.02)
    ik_t, rk_t, Ts = [], [], []
    for seed in range(args.repeats):
        env.reset(seed=seed)
        x = expert.plan(env).data
        idx = np.linspace(0, len(x) - 1, 64).round().astype(int)  # exactly T = 64 waypoints
        plan, rep = executor.plan(x[idx], env.joint_positions())
        if plan is not None:
            ik_t.append(rep.timings["ik"])
            rk_t.append(rep.timings["timing"])
            Ts.append(len(idx))
    lines = [
        "# Environment and executor timings", "",
        f"Command: `reranker env-bench --repeats {args.repeats}`  ",
        f"Machine: {_machine()}", "",
        "| measurement | value |", "|---|---|",
        f"| egocentric frame 224x224 (head camera, shadows) | {1000 * ego:.1f} ms |",
        f"| overview frame 240x320 (render()) | {1000 * over:.1f} ms |",
        f"| physics only (mj_step, {1e3 * env.physics_dt:g} ms steps, the episode's {len(env.objects)} objects) | "
        f"{phys:.0f} simulated s / wall s |",
        f"| control steps one by one (apply_action: {env.n_substeps} substeps + tracking, no rendering) | "
        f"{ctrl:.0f} simulated s / wall s |",
        f"| control steps batched (apply_actions: one mujoco.rollout call, as the executor runs plans) | "
        f"{batch:.0f} simulated s / wall s |",
        f"| IK per 64-waypoint trajectory (median of {len(ik_t)}) | {1000 * np.median(ik_t):.1f} ms |",
        f"| Ruckig timing per 64-waypoint trajectory (median) | {1000 * np.median(rk_t):.1f} ms |",
        f"| IK + Ruckig per 64-waypoint trajectory (median) | {1000 * np.median(np.add(ik_t, rk_t)):.1f} ms |",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    print(f"wrote {write_report(args.report, text)}")
    return 0
