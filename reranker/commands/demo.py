"""``reranker demo``: run seeded episodes with the scripted expert through IK + Ruckig in the env.

For each episode it saves the egocentric image (PNG) and an overview video (MP4), and prints the
task family, instruction, success, failure reason and the time of each stage.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run seeded episodes end to end and save images and videos")
    p.add_argument("--episodes", type=int, default=4, help="number of episodes (default 4, one per family)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode; episode i uses seed + i")
    p.add_argument("--out", type=Path, default=Path("outputs/demo"), help="output folder")
    p.add_argument("--video-fps", type=int, default=25, help="frames per second of the saved videos")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import gymnasium as gym
    import imageio.v2 as imageio

    import envs  # noqa: F401  (registers the ids, sets MUJOCO_GL)
    from envs.tabletop.tasks import FAMILIES
    from policies.scripted_expert import ScriptedExpert
    from reranker.executor import Executor

    if args.episodes < 1:
        raise SystemExit(f"--episodes must be >= 1; got {args.episodes}")
    args.out.mkdir(parents=True, exist_ok=True)
    executor, expert = Executor(), ScriptedExpert()
    n_ok = 0
    for i in range(args.episodes):
        family = FAMILIES[i % len(FAMILIES)]
        env = gym.make("TabletopPanda-v0", task_family=family)
        seed = args.seed + i
        t0 = time.perf_counter()
        obs, info = env.reset(seed=seed)
        t1 = time.perf_counter()
        traj = expert.plan(env)
        t2 = time.perf_counter()
        ctrl_hz = 1.0 / env.unwrapped.control_dt
        every = max(1, int(round(ctrl_hz / args.video_fps)))
        report = executor.execute(env, traj.data, record_every=every)
        stem = args.out / f"episode_{i:02d}_{family}_seed{seed}"
        imageio.imwrite(stem.with_suffix(".png"), obs["pixels"])
        if report.frames:
            imageio.mimwrite(stem.with_suffix(".mp4"), report.frames, fps=args.video_fps, macro_block_size=8)
        n_ok += report.success
        tm = report.timings
        print(f"[{i}] {family:10s} seed={seed:<4d} \"{info['task']}\"  T={len(traj)}  "
              f"success={report.success}" + ("" if report.success else f" ({report.failure_reason})")
              + f"  duration={report.duration:.2f} s  tracking={report.max_tracking_error_ee * 1000:.1f} mm  "
              f"reset={t1 - t0:.3f} s plan={t2 - t1:.3f} s ik={tm.get('ik', 0):.3f} s "
              f"ruckig={tm.get('timing', 0):.3f} s exec+render={tm.get('execution', 0):.2f} s", flush=True)
        env.close()
    print(f"{n_ok}/{args.episodes} episodes succeeded; images and videos in {args.out}/")
    return 0
