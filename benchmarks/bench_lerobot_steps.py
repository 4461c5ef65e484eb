"""LeRobot loop cost and proposal quality vs the Diffusion base's denoising steps (issue 18).

Per setting of ``denoising_steps`` (the base's own first): on ``--scenes`` seeded ``TabletopPanda-PickUp-v0``
scenes (validation seeds, neither the demonstrations' nor the test episodes'),

- **time** of a reranked decision at N (sampling the N chunks in one batched pass + ``Reranker.select``:
  feasibility, scoring, consensus, timing the winner) against the base policy's own decision (one chunk at its
  own steps), median over ``--repeats`` per scene, interleaved in one process on one thread;
- **proposal quality**: every candidate proposed for a graspable object is executed in physics from the
  reset state; the share that picks its object up (as ``diagnose_base_proposals.py`` counts).

    .venv/bin/python benchmarks/bench_lerobot_steps.py [--base reranker/lerobot_data/checkpoints/diffusion_pickup]
        [--scorer reranker/checkpoints/default] [--steps 10,5,3,2] [--n 16]
        [--report benchmarks/results/lerobot_steps.md]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(0, str(REPO))
RATIO_TARGET = 1.5


def main() -> int:
    from reranker.decision import DEFAULT_CHECKPOINT
    from reranker.reports import default_report, write_report

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="reranker/lerobot_data/checkpoints/diffusion_pickup")
    ap.add_argument("--scorer", default=str(DEFAULT_CHECKPOINT))
    ap.add_argument("--steps", default="10,5,3,2", help="denoising step counts (the first: the base's own)")
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--seed", type=int, default=100, help="first scene seed")
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quality-n", type=int, default=8, help="candidates executed per scene for proposal quality")
    ap.add_argument("--report", type=Path, default=default_report("lerobot_steps"))
    args = ap.parse_args()

    import bench_lerobot
    import gymnasium as gym
    import torch

    import envs  # noqa: F401
    from envs.tabletop import tasks as T
    from policies.lerobot_source import LeRobotObservation, LeRobotSource, observation_to_frame
    from reranker.decision import Reranker, SelectConfig
    from reranker.executor import Executor
    from reranker.scorer.bench import cpu_name

    torch.set_num_threads(1)
    load0 = os.getloadavg()
    own = bench_lerobot.own_denoising_steps(args.base)  # as trained (not the steps recorded for the reranker)
    src = LeRobotSource.from_pretrained(args.base, denoising_steps=own)
    rr = Reranker.from_pretrained(args.scorer)
    rr.config = SelectConfig(temperature=rr.config.temperature, abstain=False)
    env = gym.make("TabletopPanda-PickUp-v0")
    executor = Executor()
    steps = [int(s) for s in args.steps.split(",")]
    times = {"base": []} | {k: [] for k in steps}
    quality = {k: [0, 0] for k in steps}
    for seed in range(args.seed, args.seed + args.scenes):
        obs, info = env.reset(seed=seed)
        u = env.unwrapped
        o = LeRobotObservation(obs["pixels"], obs["agent_pos"], info["task"], u, obs["environment_state"])
        frames = [observation_to_frame(o, src.needs_env_state)]
        q0 = u.joint_positions()
        for r in range(args.repeats + 1):  # the first round warms up
            src.diffusion.num_inference_steps = own
            t0 = time.perf_counter()
            src.sample_history(frames, 1, np.random.default_rng(seed * 100 + r), observation=o)
            if r:
                times["base"].append(time.perf_counter() - t0)
            for k in steps:
                src.diffusion.num_inference_steps = k
                t0 = time.perf_counter()
                cands = src.sample_history(frames, args.n, np.random.default_rng(seed * 100 + r), observation=o)
                rr.select(obs["pixels"], info["task"], [c.trajectory for c in cands], q_start=q0)
                if r:
                    times[k].append(time.perf_counter() - t0)
        saved = u.save_state()
        graspable = {t.target for t in T.all_tasks(u.objects, np.random.default_rng(0)) if t.family == "pick_up"}
        for k in steps:
            src.diffusion.num_inference_steps = k
            for c in src.sample_history(frames, args.quality_n, np.random.default_rng(seed), observation=o):
                if c.info.get("object") not in graspable:
                    continue
                u.restore_state(saved)
                executor.execute(env, c.trajectory)
                quality[k][0] += u.objects[c.info["object"]].spec.name in bench_lerobot.picked_objects(env)
                quality[k][1] += 1
        print(f"seed {seed} done", flush=True)
    env.close()
    rr.close()
    base = statistics.median(times["base"])
    lines = ["# LeRobot loop: the Diffusion base's denoising steps, time and proposal quality", "",
             f"Command: `{' '.join(['python', *sys.argv])}`  ",
             f"Base: `{args.base}` (its own steps: {own}, scheduler {src.policy.config.noise_scheduler_type}); "
             f"scorer: `{args.scorer}` (backend `{rr.scorer.backend}`).  ",
             f"Machine: {cpu_name()}, {os.cpu_count()} cores; torch on 1 thread; load average (1, 5, 15 min) "
             + ", ".join(f"{x:.2f}" for x in load0) + " at the start, "
             + ", ".join(f"{x:.2f}" for x in os.getloadavg()) + " at the end.  ",
             f"Scenes: `TabletopPanda-PickUp-v0` seeds {args.seed}-{args.seed + args.scenes - 1}; times are medians "
             f"over {args.repeats} decisions per scene, all scenes pooled. Floor: the base policy's own decision "
             f"(one chunk at {own} steps): **{1e3 * base:.0f} ms**.", "",
             f"| denoising steps | reranked decision at N = {args.n} [ms] | ratio to the base's decision | "
             f"proposals that picked their object |", "|---:|---:|---:|---:|"]
    for k in steps:
        t = statistics.median(times[k])
        hit, n = quality[k]
        lines.append(f"| {k} | {1e3 * t:.0f} | {t / base:.2f}x{' (meets 1.5x)' if t / base <= RATIO_TARGET else ''} | "
                     f"{hit}/{n} ({100 * hit / max(n, 1):.0f}%) |")
    text = "\n".join(lines) + "\n"
    print(text)
    print(f"wrote {write_report(args.report, text)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
