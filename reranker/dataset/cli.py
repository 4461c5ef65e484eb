"""Subcommands: ``generate-dataset``, ``generate-proposals``, ``import-lerobot``, ``dataset-stats``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("generate-dataset", help="simulate, execute and label PMAP samples into LeRobotDatasets")
    p.add_argument("--config", default="configs/dataset/default.yaml",
                   help="dataset config YAML: a file, or a shipped config's name")
    p.add_argument("--out", required=True, help="output folder (resumes if it holds a partial run)")
    p.add_argument("--backend", choices=("serial", "local", "ray"),
                   help="override the config's backend (serial: one process; local: a process pool; ray)")
    p.add_argument("--workers", type=int, help="override the config's worker count (processes)")
    p.add_argument("--ray-address", help="Ray cluster address (default: start a local one)")
    p.add_argument("--seed", type=int, help="override the config's base_seed (first scene seed)")
    p.set_defaults(func=_generate)

    p = sub.add_parser("generate-proposals",
                       help="a LeRobot base policy's own proposals, executed and labelled, as PMAP training samples")
    p.add_argument("--config", default="configs/dataset/base_proposals.yaml",
                   help="proposals config YAML: a file, or a shipped config's name")
    p.add_argument("--out", required=True, help="output folder (resumes if it holds a partial run)")
    p.add_argument("--base", help="override the config's base policy (a LeRobot pretrained_model folder)")
    p.add_argument("--scenes", type=int, help="override the config's scene count")
    p.add_argument("--workers", type=int, help="override the config's worker processes")
    p.set_defaults(func=_proposals)

    p = sub.add_parser("import-lerobot", help="PMAP samples from a LeRobotDataset with per-episode success labels")
    p.add_argument("--repo-id", required=True, help="the dataset's repo id (a label offline, e.g. local/name)")
    p.add_argument("--root", required=True, help="local LeRobotDataset folder")
    p.add_argument("--labels", required=True, help="CSV episode_index,label or JSON {episode: label}")
    p.add_argument("--out", required=True, help="output folder of the PMAP samples")
    p.add_argument("--image-key", help="camera feature to use (default: the dataset's first image feature)")
    p.add_argument("--trajectory-from", choices=("state", "actions"), default="state",
                   help="build the end-effector trajectory from the recorded state or from the actions")
    p.set_defaults(func=_import)

    p = sub.add_parser("dataset-stats", help="label balance, per-family success, feasibility disagreements")
    p.add_argument("root", help="a PMAP split directory (or a dataset directory holding splits)")
    p.set_defaults(func=_stats)


def _generate(args) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.dataset.config import DatasetConfig
    from reranker.dataset.generate import generate

    cfg = DatasetConfig.from_yaml(args.config)
    changes = {k: v for k, v in (("backend", args.backend), ("workers", args.workers),
                                 ("ray_address", args.ray_address), ("base_seed", args.seed)) if v is not None}
    summary = generate(cfg.replace(**changes) if changes else cfg, args.out)
    summary.pop("selector", None)
    print(json.dumps(summary))
    return 0


def _proposals(args) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.dataset.proposals import ProposalsConfig, generate_proposals

    cfg = ProposalsConfig.from_yaml(args.config)
    changes = {k: v for k, v in (("base_policy", args.base), ("scenes", args.scenes), ("workers", args.workers))
               if v is not None}
    print(json.dumps(generate_proposals(cfg.replace(**changes) if changes else cfg, args.out)))
    return 0


def _import(args) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.dataset.importer import ImportConfig, import_lerobot

    n = import_lerobot(args.repo_id, args.root, args.labels, args.out,
                       ImportConfig(image_key=args.image_key, trajectory_from=args.trajectory_from))
    print(f"imported {n} labelled episodes into {args.out}")
    return 0


def _stats(args) -> int:
    # imported when the command runs: `reranker --help` imports every command module (ARCHITECTURE.md)
    from reranker.dataset.lerobot_io import EPISODES_FILE, read_episode_meta
    from reranker.dataset.stats import figures, markdown

    root = Path(args.root)
    dirs = [root] if (root / EPISODES_FILE).is_file() else sorted(p for p in root.iterdir()
                                                                  if (p / EPISODES_FILE).is_file())
    for d in dirs:
        print(markdown(figures(read_episode_meta(d)), title=str(d)))
    return 0
