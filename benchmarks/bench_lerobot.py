"""A trained LeRobot policy alone vs reranked (N candidates) on ``TabletopPanda``; writes benchmarks/results/lerobot.md.

Both conditions are the ``reranked`` LeRobot policy run through LeRobot's own ``rollout`` (the loop of
``lerobot-eval``: preprocess_observation, task, processors, ``select_action``, ``env.step``) on the same
seeds:

- **base**: N = 1, no feasibility filter, no abstention: the base policy's one sample, executed by the
  same executor (IK + Ruckig) the reranker uses, i.e. the policy alone;
- **reranked**: N candidates, feasibility filter on; abstention as set by ``--abstain`` (off by default:
  an untrained scorer's probabilities hover around 0.5, so a threshold would abstain at random).

Usage::

    OMP_NUM_THREADS=1 HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_lerobot.py \\
        --base outputs/lerobot/diffusion_pickup/checkpoints/last/pretrained_model [--scorer CKPT] \\
        [--episodes 20 --seed 0 --n 16 --episode-length 400] [--chunk-steps K]

Without ``--scorer`` an untrained tiny scorer (configs/scorer/tiny.yaml, seed 0) is built and the
results are labelled as such.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "benchmarks" / "results" / "lerobot.md"


def picked_objects(env) -> list[str]:
    """The objects of the scene that the pick-up predicate counts as picked up now (hindsight: as if each
    had been the instruction's target), so a failure can be told apart: nothing picked, or another object."""
    from envs.tabletop import tasks as T

    u = env.unwrapped
    picks = [t for t in T.all_tasks(u.objects, np.random.default_rng(0)) if t.family == "pick_up"]
    return [u.objects[t.target].spec.name for t in picks if u.outcome_for(t).success]


def make_vector_env(env_cfg):
    """One ``TabletopEnv`` in a ``SyncVectorEnv`` as ``lerobot.envs.factory.make_env`` builds it.

    ``autoreset_mode=SAME_STEP`` matters: LeRobot's ``rollout`` reads success only from
    ``info["final_info"]["is_success"]``, which Gymnasium >= 1.0 vector envs write in SAME_STEP mode
    only; with the default (NEXT_STEP) every success, even the episode-ending one, reads as a failure.
    The env is wrapped so that ``envs[0].picked`` holds ``picked_objects`` at the last episode's end
    (the vector env resets it in the same step, so it is read before).
    """
    import gymnasium as gym

    class RecordPicked(gym.Wrapper):
        picked: list[str] = []

        @property
        def task(self):  # LeRobot's rollout reads the instruction from envs[0] (Gymnasium wrappers forward nothing)
            return self.env.unwrapped.task

        @property
        def task_description(self):
            return self.env.unwrapped.task_description

        target: int | None = None

        def step(self, action):
            out = super().step(action)
            if out[2] or out[3]:
                self.picked = picked_objects(self.env)
                self.target = self.env.unwrapped.current_task.target
            return out

    return gym.vector.SyncVectorEnv(
        [lambda: RecordPicked(gym.make(env_cfg.gym_id, disable_env_checker=True, **env_cfg.gym_kwargs))],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def run_condition(base: str, scorer: str, *, n: int, feasibility: bool, abstain: bool, episodes: int, seed: int,
                  episode_length: int, task: str, hold_steps: int, chunk_steps: int | None = None,
                  consensus_weight: float = 1.0) -> dict:
    import torch
    from lerobot.envs.factory import make_env_pre_post_processors
    from lerobot.scripts.lerobot_eval import rollout

    from envs.lerobot_env import TabletopEnvConfig
    from lerobot_policy_reranker.configuration_reranked import RerankedConfig
    from lerobot_policy_reranker.modeling_reranked import RerankedPolicy
    from lerobot_policy_reranker.processor_reranked import make_reranked_pre_post_processors

    env_cfg = TabletopEnvConfig(task=task, episode_length=episode_length)
    cfg = RerankedConfig(base_policy_path=base, scorer_path=scorer, num_candidates=n, feasibility=feasibility,
                         abstain=abstain, device="cpu", seed=seed, abstain_hold_steps=hold_steps,
                         chunk_steps=chunk_steps, consensus_weight=consensus_weight)
    policy = RerankedPolicy(cfg)
    pre, post = make_reranked_pre_post_processors(cfg)
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=cfg)
    env = make_vector_env(env_cfg)
    successes, steps, picked, on_target, t0 = [], [], [], [], time.perf_counter()
    for ep in range(episodes):
        torch.manual_seed(seed + ep)
        first = len(policy.decisions)
        data = rollout(env, policy, env_pre, env_post, pre, post, seeds=[seed + ep])
        successes.append(bool(data["success"][0].any()))
        steps.append(int(data["done"].shape[1]))
        picked.append(bool(env.envs[0].picked))
        # target-first bases: was each executed winner proposed for the instruction's object?
        on_target += [x.winner_object == env.envs[0].target for x in policy.decisions[first:]
                      if x.winner_object is not None]
        print(f"  N={n} episode {ep} (seed {seed + ep}): success={successes[-1]} steps={steps[-1]} "
              f"picked={env.envs[0].picked}", flush=True)
    env.close()
    d = policy.decisions
    sec = {k: float(np.mean([x.seconds.get(k, 0.0) for x in d])) for k in ("sample", "feasibility", "scoring",
                                                                          "timing", "total")}
    return {"n": n, "consensus_weight": consensus_weight, "successes": successes, "steps": steps, "picked": picked,
            "on_target": on_target, "decisions": len(d),
            "abstentions": sum(x.abstained for x in d), "reasons": sorted({x.reason for x in d if x.reason}),
            "seconds": sec, "wall": time.perf_counter() - t0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the base policy's pretrained_model folder")
    ap.add_argument("--scorer", default=None, help="a PMAP scorer checkpoint (default: an untrained tiny one)")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--episode-length", type=int, default=400)
    ap.add_argument("--task", default="TabletopPanda-PickUp-v0")
    ap.add_argument("--hold-steps", type=int, default=25, help="env steps held after an abstention")
    ap.add_argument("--chunk-steps", type=int, default=None,
                    help="waypoints executed per decision (default: the base policy's n_action_steps)")
    ap.add_argument("--abstain", action="store_true", help="let the reranked policy abstain (threshold 0.5)")
    ap.add_argument("--pmap-only", action="store_true",
                    help="also run the reranked policy with the consensus term off (PMAP scores alone)")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    scorer, label = args.scorer, "given checkpoint"
    if scorer is None:
        sys.path.insert(0, str(REPO))
        from tests.test_lerobot_source import make_tiny_scorer

        d = REPO / "outputs" / "lerobot" / "tiny_scorer"
        scorer = str(d / "ckpt") if (d / "ckpt" / "model.safetensors").is_file() else str(make_tiny_scorer(d))
        label = "UNTRAINED tiny scorer (configs/scorer/tiny.yaml, seed 0): its ranking is uninformative"
    common = dict(episodes=args.episodes, seed=args.seed, episode_length=args.episode_length, task=args.task,
                  hold_steps=args.hold_steps, chunk_steps=args.chunk_steps)
    print("base (N = 1, no filter, no abstention)")
    base = run_condition(args.base, scorer, n=1, feasibility=False, abstain=False, **common)
    print(f"reranked (N = {args.n})")
    rr = run_condition(args.base, scorer, n=args.n, feasibility=True, abstain=args.abstain, **common)
    runs = [base, rr]
    if args.pmap_only:
        print(f"reranked (N = {args.n}, PMAP alone)")
        runs.append(run_condition(args.base, scorer, n=args.n, feasibility=True, abstain=args.abstain,
                                  consensus_weight=0.0, **common))
    write(args, scorer, label, runs)
    return 0


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def write(args, scorer, label, runs) -> None:
    from reranker.ablations import wilson_interval

    def rate(s):
        lo, hi = wilson_interval(sum(s), len(s))
        return f"{100 * np.mean(s):.0f} % ({sum(s)}/{len(s)}; {100 * lo:.0f}-{100 * hi:.0f})"

    base, rr = runs[0], runs[1]
    extra = rr["seconds"]["total"] - base["seconds"]["total"]
    cmd = (f"OMP_NUM_THREADS=1 HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_lerobot.py --base {args.base}"
           + (f" --scorer {args.scorer}" if args.scorer else "")
           + f" --episodes {args.episodes} --seed {args.seed} --n {args.n} --episode-length {args.episode_length}"
           + f" --hold-steps {args.hold_steps}"
           + (f" --chunk-steps {args.chunk_steps}" if args.chunk_steps else "")
           + (" --abstain" if args.abstain else "") + (" --pmap-only" if args.pmap_only else ""))
    lines = [
        "# LeRobot policy alone vs reranked",
        "",
        f"Command: `{cmd}`",
        "",
        f"Machine: {_cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}, torch on 1 thread, "
        f"no GPU; load average {os.getloadavg()[0]:.1f} at the end.",
        "",
        f"Task: `{args.task}`, seeds {args.seed}..{args.seed + args.episodes - 1} (the demonstrations used seeds "
        f">= 1000), at most {args.episode_length} env steps (50 Hz), an episode ends at its first success.",
        f"Base policy: `{args.base}`.",
        f"Scorer: {label} (`{Path(scorer).name}`).",
        f"An abstention (or a winner whose IK / timing fails) holds the robot still for {args.hold_steps} steps, "
        "then the policy decides again.",
        "",
        "Success: the instruction's object picked up (Wilson 95% interval). Picked any: some object of the scene "
        "picked up at the episode's end (the base policy does not read the instruction; with 3-6 objects, "
        "the instruction names one of them). Winner for the instruction's object: of the executed decisions, "
        "the share whose winner the (target-first) base proposed for the object the instruction names.",
        "",
        "| condition | success | picked any object | winner for the instruction's object | decisions | abstentions "
        "| time per decision [s] (sample / feasibility / scoring / timing) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        if r["n"] == 1:
            name = "base policy alone (N = 1)"
        else:
            terms = "PMAP + consensus" if r["consensus_weight"] > 0 else "PMAP alone"
            name = (f"reranked (N = {r['n']}, feasibility on, {terms}, abstention {'on' if args.abstain else 'off'})")
        s = r["seconds"]
        tgt = rate(r["on_target"]) if r["on_target"] else "-"
        lines.append(f"| {name} | {rate(r['successes'])} | {rate(r['picked'])} | {tgt} | {r['decisions']} | {r['abstentions']} {r['reasons'] or ''} | "
                     f"{s['total']:.2f} ({s['sample']:.2f} / {s['feasibility']:.2f} / {s['scoring']:.3f} / "
                     f"{s['timing']:.3f}) |")
    lines += ["", f"Extra time per decision (reranked - base): **{extra:.2f} s**.", ""]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
