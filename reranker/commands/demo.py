"""``reranker demo``: the main job, the whole pipeline on a few seeded episodes.

For each episode: N candidates from the VLA-like sampler, the feasibility filter, the PMAP scorer,
Ruckig timing of the winner and its execution. It saves the egocentric image with every candidate
drawn on it (projected with the camera model, coloured by calibrated p(aligned), infeasible ones
grey and crossed, the winner outlined; the instruction above, the colour bar, a legend and the outcome
below), a video of the execution, and prints one line per episode:
instruction, N, infeasible count, the chosen candidate's probability, the outcome and the stage times.

``--expert`` runs the scripted expert alone instead (the foundation's demo).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run seeded episodes end to end and save images and videos")
    p.add_argument("--episodes", type=int, default=4, help="number of episodes (4: one per task family)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode; episode i uses seed + i")
    p.add_argument("--out", type=Path, default=Path("outputs/demo"), help="output folder")
    p.add_argument("--video-fps", type=int, default=25, help="[Hz] frames per second of the saved videos")
    p.add_argument("--n", type=int, default=16, help="candidate trajectories per decision")
    p.add_argument("--scorer", type=Path, default=None,
                   help="scorer checkpoint folder (default: the model shipped with the project)")
    p.add_argument("--expert", action="store_true", help="run the scripted expert alone (no reranking)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.episodes < 1 or args.n < 1:
        raise SystemExit(f"--episodes and --n must be >= 1; got {args.episodes}, {args.n}")
    return run_expert(args) if args.expert else run_pipeline(args)


def run_pipeline(args: argparse.Namespace) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    import gymnasium as gym
    import imageio.v2 as imageio

    import envs  # noqa: F401
    from policies.vla_sampler import VLALikeSampler
    from reranker.decision import DEFAULT_CHECKPOINT, Reranker
    from reranker.pipeline import Pipeline
    from reranker.viz import draw_candidates

    args.out.mkdir(parents=True, exist_ok=True)
    reranker = Reranker.from_pretrained(args.scorer or DEFAULT_CHECKPOINT)
    pipe = Pipeline(VLALikeSampler(), reranker)
    env = gym.make("TabletopPanda-v0")
    every = max(1, int(round(1.0 / env.unwrapped.control_dt / args.video_fps)))
    wins = 0
    for i in range(args.episodes):
        seed = args.seed + i
        d = pipe.run(env, seed, args.n, "reranker", record_every=every)
        res, sel, report = d.result, d.selection, d.report
        stem = args.out / f"episode_{i:02d}_seed{seed}"
        outcome = ("abstained: nothing executed" if res.abstained
                   else "success" if res.success else f"failed ({res.failure_reason})")
        feasible = [s.feasible if s.checked else None for s in sel.scores]  # None: ranked below, never checked
        sel_image = draw_candidates(d.image, env, [c.trajectory for c in d.candidates],
                                    [s.p_aligned for s in sel.scores], feasible, sel.index,
                                    instruction=res.instruction, outcome=outcome)
        imageio.imwrite(stem.with_name(stem.name + "_candidates.png"), sel_image)
        if report is not None and report.frames:
            imageio.mimwrite(stem.with_suffix(".mp4"), report.frames, fps=args.video_fps, macro_block_size=8)
        wins += res.success
        t = res.timings
        p = "abstained" if res.abstained else f"p={res.p_chosen:.2f}"
        print(f"[{i}] seed={seed} \"{res.instruction}\"  N={res.n} infeasible={res.n_infeasible}  chosen="
              f"{res.chosen} ({res.chosen_family}, {p})  success={res.success}"
              + ("" if res.success else f" ({res.failure_reason})")
              + "  times [s]: " + " ".join(f"{k}={v:.3f}" for k, v in t.items()), flush=True)
    env.close()
    print(f"{wins}/{args.episodes} episodes succeeded; images and videos in {args.out}/")
    return 0


def run_expert(args: argparse.Namespace) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    import gymnasium as gym
    import imageio.v2 as imageio

    import envs  # noqa: F401  (registers the ids)
    from envs.tabletop.tasks import FAMILIES
    from policies.scripted_expert import ScriptedExpert
    from reranker.executor import Executor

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
