"""``reranker lerobot-record`` (expert demonstrations -> LeRobotDataset) and ``reranker lerobot-merge``.

``reranker --help`` imports every command module, so the recording code (MuJoCo, LeRobot) is imported inside
the commands."""

from __future__ import annotations

import argparse


def _record(args) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.lerobot_data.record import record

    stats = record(args.root, episodes=args.episodes, family=None if args.family == "any" else args.family,
                   seed=args.seed, stride=args.stride, images=args.images, action_space=args.action_space,
                   target_first=not args.scene_order, overwrite=args.overwrite)
    print(f"{stats.episodes} episodes, {stats.frames} frames in {stats.seconds:.1f} s "
          f"({stats.expert_failures} expert failures skipped) -> {args.root}")
    return 0


def _merge(args) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.lerobot_data.record import merge

    n = merge(args.roots, args.out, overwrite=args.overwrite)
    print(f"{n} episodes from {len(args.roots)} datasets -> {args.out}")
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
