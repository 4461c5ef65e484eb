"""``reranker lerobot-record`` (expert demonstrations -> LeRobotDataset) and ``reranker lerobot-wrap``
(a saved LeRobot policy + a scorer -> a saved ``reranked`` policy for ``lerobot-eval --policy.path``)."""

from __future__ import annotations

import argparse
from pathlib import Path


def save_reranked(out: str | Path, **fields) -> Path:
    """Build a ``RerankedConfig`` from ``fields``, the policy and its processors, and save all three to ``out``."""
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_policy_reranker.configuration_reranked import RerankedConfig
    from lerobot_policy_reranker.modeling_reranked import RerankedPolicy
    from lerobot_policy_reranker.processor_reranked import make_reranked_pre_post_processors

    cfg = RerankedConfig(**fields)
    policy = RerankedPolicy(cfg)
    # The wrapper's features are the base's inputs plus the image the scorer reads; its action is the env's
    # (joint targets + gripper), whatever the base policy's action representation (joint or end-effector).
    cfg.input_features = {**policy.base.config.input_features}
    cfg.input_features.setdefault("observation.image", PolicyFeature(FeatureType.VISUAL, (3, 224, 224)))
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (policy.source.robot.nq + 1,))}
    out = Path(out)
    policy.save_pretrained(out)
    pre, post = make_reranked_pre_post_processors(cfg)
    pre.save_pretrained(out)
    post.save_pretrained(out)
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
                        robot=args.robot, feasibility=not args.no_feasibility, abstain=not args.no_abstain,
                        threshold=args.threshold, device="cpu")
    print(f"saved the reranked policy to {out}; evaluate it with\n  HF_HUB_OFFLINE=1 lerobot-eval "
          f"--policy.path={out} --env.type=tabletop --env.discover_packages_path=envs --eval.n_episodes=10 "
          "--eval.batch_size=1")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("lerobot-record", help="scripted-expert demonstrations as a LeRobotDataset")
    p.add_argument("--root", required=True, help="dataset folder (must not exist unless --overwrite)")
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--family", default="pick_up", help="task family, or 'any'")
    p.add_argument("--seed", type=int, default=1000, help="first env seed (then +1 per episode)")
    p.add_argument("--stride", type=int, default=10, help="env steps per dataset frame (10: 5 Hz)")
    p.add_argument("--images", action="store_true", help="also store the head camera (observation.image)")
    p.add_argument("--action-space", default="ee", choices=["joint", "ee"],
                   help="actions as joint waypoints (8,) or end-effector waypoints (10,) = xyz + 6D rotation + gripper")
    p.add_argument("--scene-order", action="store_true",
                   help="keep environment_state in scene order (default: the instruction's object first, so a "
                        "policy learns to pick up the object in slot 0; its candidate source then proposes "
                        "one candidate per object)")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=_record)

    p = subparsers.add_parser("lerobot-merge", help="concatenate recorded datasets (e.g. one per core) into one")
    p.add_argument("--roots", nargs="+", required=True, help="the recorded dataset folders")
    p.add_argument("--out", required=True)
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=_merge)

    p = subparsers.add_parser("lerobot-wrap", help="save a `reranked` LeRobot policy around a saved base policy")
    p.add_argument("--base", required=True, help="the base policy's pretrained_model folder")
    p.add_argument("--scorer", required=True, help="a PMAP scorer checkpoint folder")
    p.add_argument("--out", required=True)
    p.add_argument("--n", type=int, default=16, help="candidates per decision")
    p.add_argument("--robot", default="panda")
    p.add_argument("--threshold", type=float, default=0.5)
    p.add_argument("--no-feasibility", action="store_true")
    p.add_argument("--no-abstain", action="store_true")
    p.set_defaults(func=_wrap)
