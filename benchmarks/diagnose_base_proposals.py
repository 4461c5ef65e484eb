"""How good are a target-first base policy's proposals, on their own? For each scene, N candidates are sampled
at the reset state (the objects dealt to the rows as at a decision); every candidate proposed for a graspable
object is executed from that same state (``Executor.execute``), and it counts if the object it was proposed for
ends up picked up (the hindsight pick-up predicate of ``bench_lerobot.picked_objects``).

Usage::

    OMP_NUM_THREADS=1 HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/diagnose_base_proposals.py \\
        --base reranker/lerobot_data/checkpoints/diffusion_pickup --seed 100 --scenes 5 --n 8
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="a target-first base policy's pretrained_model folder")
    ap.add_argument("--seed", type=int, default=100, help="first scene seed (the demonstrations use >= 1000)")
    ap.add_argument("--scenes", type=int, default=5)
    ap.add_argument("--n", type=int, default=8, help="candidates per scene")
    ap.add_argument("--denoising-steps", type=int, default=None,
                    help="the Diffusion base's num_inference_steps (default: as recorded in its "
                         "reranker_source.json, else its own)")
    args = ap.parse_args()

    import bench_lerobot
    import gymnasium as gym
    import torch

    import envs  # noqa: F401
    from envs.tabletop import tasks
    from policies.lerobot_source import LeRobotObservation, LeRobotSource
    from reranker.executor import Executor

    torch.set_num_threads(1)
    src = LeRobotSource.from_pretrained(args.base, denoising_steps=args.denoising_steps)
    if not src.target_first:
        raise SystemExit(f"{args.base} is not a target-first policy (reranker_source.json): its candidates name no "
                         "object")
    env = gym.make("TabletopPanda-PickUp-v0")
    executor = Executor()
    hits, tried, outcomes = 0, 0, {}
    for seed in range(args.seed, args.seed + args.scenes):
        obs, info = env.reset(seed=seed)
        u = env.unwrapped
        saved = u.save_state()
        graspable = {t.target for t in tasks.all_tasks(u.objects, np.random.default_rng(0)) if t.family == "pick_up"}
        o = LeRobotObservation(obs["pixels"], obs["agent_pos"], info["task"], u, obs["environment_state"])
        for c in src.sample(o, args.n, np.random.default_rng(seed)):
            if c.info["object"] not in graspable:
                continue
            u.restore_state(saved)
            report = executor.execute(env, c.trajectory)
            ok = u.objects[c.info["object"]].spec.name in bench_lerobot.picked_objects(env)
            hits, tried = hits + ok, tried + 1
            key = "picked its object" if ok else f"{report.status.name.lower()}: {report.failure_reason}"
            outcomes[key] = outcomes.get(key, 0) + 1
        print(f"seed {seed}: {hits}/{tried} so far", flush=True)
    env.close()
    steps = src.diffusion.num_inference_steps if src.diffusion is not None else None
    print(f"{hits}/{tried} candidates proposed for a graspable object picked it up "
          f"({100 * hits / max(tried, 1):.0f}%; denoising steps {steps}); outcomes: {outcomes}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
