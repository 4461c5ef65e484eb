"""A LeRobot policy alone vs reranked (N candidates) on ``TabletopPanda``: the README's ``lerobot-eval`` command.

Every condition is a ``lerobot-eval`` command line (``lerobot_eval_args``; the reranked one is the README's,
character for character, ``tests/test_lerobot_readme.py``), parsed into lerobot-eval's own
``EvalPipelineConfig`` and run by the functions lerobot-eval's ``eval_main`` runs: ``set_seed``,
``make_policy``, ``make_pre_post_processors``, ``make_env_pre_post_processors`` and ``eval_policy`` with
``start_seed = --seed`` (episode i: seed + i). So the defaults (abstention off, 25 hold steps, 400 steps, N =
16) are the plugin's and the env config's, and ``lerobot-eval`` with the same flags gives the same numbers.
The one addition: the vector env (built as ``lerobot.envs.factory.make_env`` builds it) records which objects
were picked up at each episode's end, for the "picked any object" column.

- **base**: ``--policy.num_candidates=1 --policy.feasibility=false``: the base policy's one sample, executed by
  the same executor (IK + Ruckig), i.e. the policy alone;
- **reranked**: the README's command (N candidates, feasibility filter, PMAP + consensus, abstention off);
- **reranked, PMAP alone** (``--pmap-only``): the same with ``--policy.consensus_weight=0``.

Usage (the README's figures; writes outputs/benchmarks/lerobot.md unless ``--report`` says otherwise)::

    OMP_NUM_THREADS=1 HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_lerobot.py --episodes 20 --seed 0 \\
        --pmap-only [--base DIR --scorer DIR --n 16 --episode-length 400] [--report benchmarks/results/lerobot.md]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")

SHIPPED_BASE = "reranker/lerobot_data/checkpoints/diffusion_pickup"  # as the README writes them (repository paths)
SHIPPED_SCORER = "reranker/checkpoints/default"


def _defaults():
    """The plugin's and the env config's defaults: the benchmark's flags default to them."""
    from envs.lerobot_env import TabletopEnvConfig
    from lerobot_policy_reranker.configuration_reranked import RerankedConfig

    policy = {f.name: f.default for f in dataclasses.fields(RerankedConfig)}
    env = {f.name: f.default for f in dataclasses.fields(TabletopEnvConfig)}
    return policy, env


def lerobot_eval_args(*, base: str = SHIPPED_BASE, scorer: str = SHIPPED_SCORER, n: int | None = None,
                      episodes: int = 20, seed: int = 0, task: str | None = None, episode_length: int | None = None,
                      extra: tuple[str, ...] = ()) -> list[str]:
    """The ``lerobot-eval`` flags of one condition; with the defaults, the README's command."""
    policy, env = _defaults()
    return ["--policy.type=reranked", f"--policy.base_policy_path={base}", f"--policy.scorer_path={scorer}",
            f"--policy.num_candidates={policy['num_candidates'] if n is None else n}", "--env.type=tabletop",
            f"--env.task={task or env['task']}",
            f"--env.episode_length={env['episode_length'] if episode_length is None else episode_length}",
            f"--seed={seed}", f"--eval.n_episodes={episodes}", "--eval.batch_size=1", *extra]


def picked_objects(env) -> list[str]:
    """The objects of the scene that the pick-up predicate counts as picked up now (hindsight: as if each
    had been the instruction's target), so a failure can be told apart: nothing picked, or another object."""
    from envs.tabletop import tasks

    u = env.unwrapped
    picks = [t for t in tasks.all_tasks(u.objects, np.random.default_rng(0)) if t.family == "pick_up"]
    return [u.objects[t.target].spec.name for t in picks if u.outcome_for(t).success]


def make_vector_env(env_cfg):
    """One env in a ``SyncVectorEnv`` as ``lerobot.envs.factory.make_env`` builds it (``autoreset_mode=SAME_STEP``,
    without which LeRobot's ``rollout`` reads every success as a failure), wrapped so that ``envs[0].episodes``
    lists (picked objects, the instruction's object) at each episode's end, read before the vector env resets it."""
    import gymnasium as gym

    class RecordPicked(gym.Wrapper):
        def __init__(self, env):
            super().__init__(env)
            self.episodes: list[tuple[list[str], int]] = []

        @property
        def task(self):  # LeRobot's rollout reads the instruction from envs[0] (Gymnasium wrappers forward nothing)
            return self.env.unwrapped.task

        @property
        def task_description(self):
            return self.env.unwrapped.task_description

        @property
        def picked(self) -> list[str]:
            return self.episodes[-1][0] if self.episodes else []

        def step(self, action):
            out = super().step(action)
            if out[2] or out[3]:
                self.episodes.append((picked_objects(self.env), self.env.unwrapped.current_task.target))
            return out

    return gym.vector.SyncVectorEnv(
        [lambda: RecordPicked(gym.make(env_cfg.gym_id, disable_env_checker=env_cfg.disable_env_checker,
                                       **env_cfg.gym_kwargs))],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def run_condition(eval_args: list[str]) -> dict:
    """One ``lerobot-eval`` run (module docstring) of ``eval_args``; per-episode and per-decision figures."""
    import draccus
    import torch
    from lerobot.configs.eval import EvalPipelineConfig
    from lerobot.envs.factory import make_env_pre_post_processors
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy
    from lerobot.utils.random_utils import set_seed

    import lerobot_policy_reranker  # noqa: F401  (registers the policy type and the env config, as LeRobot's CLIs do)

    cfg = draccus.parse(EvalPipelineConfig, args=eval_args)
    set_seed(cfg.seed)
    env = make_vector_env(cfg.env)
    policy = make_policy(cfg=cfg.policy, env_cfg=cfg.env, rename_map=cfg.rename_map)
    policy.eval()
    pre, post = make_pre_post_processors(
        policy_cfg=cfg.policy, pretrained_path=cfg.policy.pretrained_path,
        preprocessor_overrides={"device_processor": {"device": str(policy.config.device)},
                                "rename_observations_processor": {"rename_map": cfg.rename_map}})
    env_pre, env_post = make_env_pre_post_processors(env_cfg=cfg.env, policy_cfg=cfg.policy)
    t0 = time.perf_counter()
    with torch.no_grad():
        info = eval_policy(env, policy, env_pre, env_post, pre, post, n_episodes=cfg.eval.n_episodes,
                           start_seed=cfg.seed)
    wall = time.perf_counter() - t0
    episodes = env.envs[0].episodes
    env.close()
    per_episode = info["per_episode"]
    successes = [bool(e["success"]) for e in per_episode]
    d = policy.decisions
    starts = [i for i, x in enumerate(d) if x.step == 0] + [len(d)]  # each episode's first decision is at step 0
    on_target = []  # target-first bases: was each executed winner proposed for the instruction's object?
    records = []  # per decision: what was proposed, what passed, what the scorer thought, what ran
    for ep, ((_, target), a, b) in enumerate(zip(episodes, starts[:-1], starts[1:], strict=False)):
        on_target += [x.winner_object == target for x in d[a:b] if x.winner_object is not None]
        records += [decision_record(x, ep, target) for x in d[a:b]]
    for e, (picked, _) in zip(per_episode, episodes, strict=False):
        print(f"  episode {e['episode_ix']} (seed {e['seed']}): success={e['success']} picked={picked}", flush=True)
    # medians over the decisions after the process's first, which also builds the scorer's ONNX session and
    # compiles the checker's kernels (seconds, reported apart as "first"; a mean would spread it over the run)
    warm = d[1:] or d
    sec = {k: float(np.median([x.seconds.get(k, 0.0) for x in warm])) if warm else 0.0
           for k in ("sample", "feasibility", "scoring", "timing", "total")}
    sec["first"] = float(d[0].seconds.get("total", 0.0)) if d else 0.0
    c = cfg.policy
    return {"n": c.num_candidates, "consensus_weight": c.consensus_weight, "abstain": c.abstain, "args": eval_args,
            "successes": successes, "picked": [bool(p) for p, _ in episodes], "on_target": on_target,
            "decisions": len(d), "abstentions": sum(x.abstained for x in d),
            "trace": [(x.step, x.winner) for x in d],  # (env step, executed candidate or None) per decision
            "reasons": sorted({x.reason for x in d if x.reason}), "seconds": sec, "wall": wall,
            "seeds": [e["seed"] for e in per_episode], "records": records,
            "retreats": [sum(r.planned for r in policy.retreats), sum(not r.planned for r in policy.retreats)]}


def decision_record(x, episode: int, target: int) -> dict:
    """One ``Decision`` of the reranked policy as plain JSON: the episode, the instruction's object, every candidate's
    object, verdict (and the feasibility reasons of an infeasible one), calibrated p(aligned) and total score, and
    the winner (None when it held still), and the decision's stage times [s]."""
    return {"episode": episode, "step": x.step, "target": int(target), "winner": x.winner, "abstained": x.abstained,
            "objects": list(x.objects), "feasible": [s.feasible for s in x.scores],
            "reasons": [list(s.reasons) for s in x.scores],
            "p_aligned": [round(s.p_aligned, 4) for s in x.scores], "total": [round(s.total, 4) for s in x.scores],
            "seconds": {k: round(float(v), 5) for k, v in x.seconds.items()}}


def own_denoising_steps(base: str | Path) -> int | None:
    """A Diffusion base's own ``num_inference_steps`` (its ``config.json``; ``num_train_timesteps`` when
    null); None for another policy type."""
    cfg = json.loads((Path(base) / "config.json").read_text())
    if cfg.get("type") != "diffusion":
        return None
    return int(cfg.get("num_inference_steps") or cfg["num_train_timesteps"])


def main() -> int:
    from reranker.reports import default_report

    policy, env = _defaults()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--base", default=SHIPPED_BASE, help="the base policy's folder (a checkpoint's pretrained_model)")
    ap.add_argument("--scorer", default=SHIPPED_SCORER, help="PMAP scorer checkpoint folder")
    ap.add_argument("--episodes", type=int, default=20,
                    help="episodes per condition (seeds seed .. seed + episodes - 1)")
    ap.add_argument("--seed", type=int, default=0,
                    help="first env seed (the shipped base's demonstrations used seeds >= 1000)")
    ap.add_argument("--n", type=int, default=policy["num_candidates"], help="candidates per decision (reranked)")
    ap.add_argument("--episode-length", type=int, default=env["episode_length"], help="env steps (50 Hz) per episode")
    ap.add_argument("--task", default=env["task"], help="gym id of the task family")
    ap.add_argument("--hold-steps", type=int, default=policy["abstain_hold_steps"],
                    help="env steps held still after an abstention")
    ap.add_argument("--chunk-steps", type=int, default=None,
                    help="waypoints executed per decision (default: the base policy's n_action_steps)")
    ap.add_argument("--denoising-steps", type=int, default=None,
                    help="the Diffusion base's num_inference_steps in the reranked conditions (default: as recorded "
                         "in its reranker_source.json, else its own; the base alone always samples with its own)")
    ap.add_argument("--abstain", action="store_true", help="let the reranked policy abstain (below --policy.threshold)")
    ap.add_argument("--pmap-only", action="store_true",
                    help="also run the reranked policy with the consensus term off (PMAP scores alone)")
    ap.add_argument("--consensus-weight", type=float, default=None,
                    help="the reranked condition's --policy.consensus_weight (default: the plugin's)")
    ap.add_argument("--retreat", action="store_true",
                    help="--policy.retreat=true in the reranked conditions: back to the start pose after each executed "
                         "motion, before deciding again")
    ap.add_argument("--skip-base", action="store_true",
                    help="leave out the base-alone condition (it does not depend on --scorer: one candidate, no "
                         "choice), e.g. to compare scorers")
    ap.add_argument("--decisions", type=Path, default=None,
                    help="also write every decision of every condition (candidates' objects, verdicts, p(aligned), "
                         "scores, the winner) as JSON, for diagnosis")
    ap.add_argument("--report", type=Path, default=default_report("lerobot"),
                    help="Markdown report (benchmarks/results/lerobot.md updates the tracked figures)")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    extra = tuple(f for f, on in ((f"--policy.abstain_hold_steps={args.hold_steps}",
                                   args.hold_steps != policy["abstain_hold_steps"]),
                                  (f"--policy.chunk_steps={args.chunk_steps}", args.chunk_steps is not None),
                                  ("--policy.abstain=true", args.abstain)) if on)
    common = dict(base=args.base, scorer=args.scorer, episodes=args.episodes, seed=args.seed, task=args.task,
                  episode_length=args.episode_length)
    own = own_denoising_steps(args.base)  # the base alone samples as it was trained
    conditions = [("base policy alone (N = 1)",
                   lerobot_eval_args(n=1, extra=(*extra, "--policy.feasibility=false",
                                                 *((f"--policy.denoising_steps={own}",) if own else ())), **common)),
                  None]
    if args.denoising_steps is not None:  # the reranked conditions only (else as recorded for the base)
        extra = (*extra, f"--policy.denoising_steps={args.denoising_steps}")
    if args.retreat:  # the reranked conditions only
        extra = (*extra, "--policy.retreat=true")
    weight = () if args.consensus_weight is None else (f"--policy.consensus_weight={args.consensus_weight:g}",)
    conditions[1] = (None, lerobot_eval_args(n=args.n, extra=(*extra, *weight), **common))
    if args.pmap_only:
        conditions.append((None, lerobot_eval_args(n=args.n, extra=(*extra, "--policy.consensus_weight=0"), **common)))
    if args.skip_base:
        conditions = conditions[1:]
    runs = []
    for label, eval_args in conditions:
        print(f"lerobot-eval {' '.join(eval_args)}", flush=True)
        runs.append({**run_condition(eval_args), "label": label})
    write(args, runs)
    if args.decisions is not None:
        args.decisions.parent.mkdir(parents=True, exist_ok=True)
        args.decisions.write_text(json.dumps([{"label": r["label"], "args": r["args"], "records": r["records"]}
                                              for r in runs], indent=1))
        print(f"wrote {args.decisions}")
    return 0


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def write(args, runs) -> None:
    from reranker.ablations import wilson_interval
    from reranker.reports import write_report

    def rate(s):
        lo, hi = wilson_interval(sum(s), len(s))
        return f"{100 * np.mean(s):.0f} % ({sum(s)}/{len(s)}; {100 * lo:.0f}-{100 * hi:.0f})"

    base = None if args.skip_base else runs[0]
    rr = runs[0 if base is None else 1]
    extra = None if base is None else rr["seconds"]["total"] - base["seconds"]["total"]
    cmd = " ".join(["OMP_NUM_THREADS=1 HF_HUB_OFFLINE=1 .venv/bin/python", *sys.argv])
    lines = [
        "# LeRobot policy alone vs reranked", "",
        f"Command: `{cmd}`", "",
        f"Machine: {_cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}, torch on 1 thread, "
        f"no GPU; load average {os.getloadavg()[0]:.1f} at the end.", "",
        f"Task: `{args.task}`, seeds {args.seed}..{args.seed + args.episodes - 1} (the demonstrations used seeds "
        f">= 1000), at most {args.episode_length} env steps (50 Hz), an episode ends at its first success.",
        f"Base policy: `{args.base}`. Scorer: `{args.scorer}`.",
        f"An abstention (or a winner whose IK / timing fails) holds the robot still for {args.hold_steps} steps, "
        "then the policy decides again.", "",
        "Each condition is this `lerobot-eval` command, run through lerobot-eval's own functions "
        "(`benchmarks/bench_lerobot.py`); the reranked one is the README's:", "",
        *[f"- `lerobot-eval {' '.join(r['args'])}`" for r in runs], "",
        "Success: the instruction's object picked up (Wilson 95% interval). Picked any: some object of the scene "
        "picked up at the episode's end (the base policy does not read the instruction; with 3-6 objects, "
        "the instruction names one of them). Winner for the instruction's object: of the executed decisions, "
        "the share whose winner the (target-first) base proposed for the object the instruction names.", "",
        "| condition | success | picked any object | winner for the instruction's object | decisions | abstentions "
        "| time per decision [ms], median after the first (sample / feasibility / scoring / timing) | the first "
        "decision [s] (warm-up) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        terms = "PMAP + consensus" if r["consensus_weight"] > 0 else "PMAP alone"
        name = r["label"] or (f"reranked (N = {r['n']}, feasibility on, {terms}, "
                              f"abstention {'on' if r['abstain'] else 'off'})")
        s = r["seconds"]
        tgt = rate(r["on_target"]) if r["on_target"] else "-"
        lines.append(f"| {name} | {rate(r['successes'])} | {rate(r['picked'])} | {tgt} | {r['decisions']} | "
                     f"{r['abstentions']} {r['reasons'] or ''} | {1e3 * s['total']:.1f} ({1e3 * s['sample']:.1f} / "
                     f"{1e3 * s['feasibility']:.1f} / {1e3 * s['scoring']:.1f} / {1e3 * s['timing']:.1f}) | "
                     f"{s.get('first', 0.0):.2f} |")
    for r in runs:  # the executed decisions by when they were taken: at the reset, or after a first motion
        recs = [x for x in r.get("records", []) if x["winner"] is not None and x["objects"]]
        if recs and r["label"] is None:
            first = [x["objects"][x["winner"]] == x["target"] for x in recs if x["step"] == 0]
            later = [x["objects"][x["winner"]] == x["target"] for x in recs if x["step"] > 0]
            terms = "PMAP + consensus" if r["consensus_weight"] > 0 else "PMAP alone"
            lines += ["", f"Winner for the instruction's object (N = {r['n']}, {terms}): at the episode's first "
                      f"decision {rate(first) if first else '-'}, at a later one (after the first motion did not "
                      f"succeed) {rate(later) if later else '-'}."]
            planned, refused = r.get("retreats", (0, 0))
            if planned or refused:
                lines.append(f"Retreats to the start pose before a later decision: {planned} planned, {refused} "
                             "refused by their checks (the decision then taken from where the arm was).")
    lines += ["", "The base alone was not run (`--skip-base`)." if extra is None else
              f"Extra time per decision (reranked - base): **{1e3 * extra:.1f} ms**; the reranked decision takes "
              f"**{rr['seconds']['total'] / base['seconds']['total']:.2f}x** the base policy's alone (medians).", ""]
    text = "\n".join(lines)
    print(text)
    print(f"wrote {write_report(args.report, text)}")


if __name__ == "__main__":
    sys.exit(main())
