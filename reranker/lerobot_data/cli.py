"""``reranker lerobot-record`` (expert demonstrations -> LeRobotDataset) and ``reranker lerobot-wrap``
(a saved LeRobot policy + a scorer -> a saved ``reranked`` policy for ``lerobot-eval --policy.path``)."""

from __future__ import annotations

import argparse
from pathlib import Path


def save_reranked(out: str | Path, **fields) -> Path:
    """Build a ``RerankedConfig`` from ``fields`` and the policy, and save it to ``out``: a self-contained folder
    (the base policy in ``base/``, the scorer in ``scorer/``, a model card; ``RerankedPolicy`` module docstring)."""
    from lerobot_policy_reranker.configuration_reranked import RerankedConfig
    from lerobot_policy_reranker.modeling_reranked import RerankedPolicy

    out = Path(out)
    RerankedPolicy(RerankedConfig(**fields)).save_pretrained(out)
    return out


def _record(args) -> int:
    from reranker.lerobot_data.record import record

    stats = record(args.root, episodes=args.episodes, family=None if args.family == "any" else args.family,
                   seed=args.seed, stride=args.stride, images=args.images, action_space=args.action_space,
                   target_first=not args.scene_order, overwrite=args.overwrite)
    print(f"{stats.episodes} episodes, {stats.frames} frames in {stats.seconds:.1f} s "
          f"({stats.expert_failures} expert failures skipped) -> {args.root}")
    return 0


def _merge(args) -> int:
    from reranker.lerobot_data.record import merge

    n = merge(args.roots, args.out, overwrite=args.overwrite)
    print(f"{n} episodes from {len(args.roots)} datasets -> {args.out}")
    return 0


def _wrap(args) -> int:
    out = save_reranked(args.out, base_policy_path=args.base, scorer_path=args.scorer, num_candidates=args.n,
                        robot=args.robot, feasibility=not args.no_feasibility, abstain=args.abstain,
                        threshold=args.threshold, consensus_weight=args.consensus_weight, device="cpu")
    print(f"saved the reranked policy to {out}/ (base/ and scorer/ inside: move or push it as it is); evaluate it with"
          f"\n  HF_HUB_OFFLINE=1 lerobot-eval --policy.path={out} --env.type=tabletop --env.episode_length=400 "
          "--seed=0 --eval.n_episodes=20 --eval.batch_size=1")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("lerobot-record", help="scripted-expert demonstrations as a LeRobotDataset")
    p.add_argument("--root", required=True, help="dataset folder (must not exist unless --overwrite)")
    p.add_argument("--episodes", type=int, default=300, help="successful demonstrations to record")
    p.add_argument("--family", default="pick_up", help="task family, or 'any'")
    p.add_argument("--seed", type=int, default=1000, help="first env seed (then +1 per episode)")
    p.add_argument("--stride", type=int, default=10, help="env steps (50 Hz) per dataset frame (10: 5 Hz frames)")
    p.add_argument("--images", action="store_true", help="also store the head camera (observation.image)")
    p.add_argument("--action-space", default="ee", choices=["joint", "ee"],
                   help="actions as joint waypoints (8,) or end-effector waypoints (10,) = xyz + 6D rotation + gripper")
    p.add_argument("--scene-order", action="store_true",
                   help="keep environment_state in scene order (default: the instruction's object first, so a "
                        "policy learns to pick up the object in slot 0; its candidate source then proposes "
                        "one candidate per object)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset folder")
    p.set_defaults(func=_record)

    p = subparsers.add_parser("lerobot-merge", help="concatenate recorded datasets (e.g. one per core) into one")
    p.add_argument("--roots", nargs="+", required=True, help="the recorded dataset folders")
    p.add_argument("--out", required=True, help="output dataset folder")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.set_defaults(func=_merge)

    p = subparsers.add_parser("lerobot-wrap", help="save a saved LeRobot policy + a scorer as one portable `reranked` "
                              "policy folder for lerobot-eval --policy.path")
    p.add_argument("--base", required=True, help="the base policy's folder (a lerobot-train checkpoint's pretrained_model)")
    p.add_argument("--scorer", default=None, help="PMAP scorer checkpoint folder (default: the shipped scorer)")
    p.add_argument("--out", required=True, help="output folder (the base and the scorer are copied into it)")
    p.add_argument("--n", type=int, default=16, help="candidate trajectories per decision")
    p.add_argument("--robot", default="panda", help="robot config name (configs/robots/<name>.yaml)")
    p.add_argument("--abstain", action="store_true",
                   help="hold still when the best calibrated p(aligned) is below --threshold (default: always execute "
                        "the best feasible candidate)")
    p.add_argument("--threshold", type=float, default=0.5, help="p(aligned) threshold in [0, 1] of --abstain")
    p.add_argument("--consensus-weight", type=float, default=1.0,
                   help="weight of the consensus term (0: PMAP scores alone rank the candidates)")
    p.add_argument("--no-feasibility", action="store_true", help="skip the feasibility filter (an ablation)")
    p.set_defaults(func=_wrap)
