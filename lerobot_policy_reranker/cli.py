"""``reranker lerobot-wrap``: a saved LeRobot policy + a scorer -> a saved ``reranked`` policy for
``lerobot-eval --policy.path``.

``reranker --help`` imports every command module, so the policy (torch, LeRobot) is imported inside
``save_reranked``."""

from __future__ import annotations

import argparse
from pathlib import Path


def save_reranked(out: str | Path, **fields) -> Path:
    """Build a ``RerankedConfig`` from ``fields`` and the policy, and save it to ``out``: a self-contained folder
    (the base policy in ``base/``, the scorer in ``scorer/``, a model card; ``RerankedPolicy`` module docstring)."""
    # imported when the command runs: `reranker --help` imports this module (the module docstring)
    from lerobot_policy_reranker.configuration_reranked import RerankedConfig
    from lerobot_policy_reranker.modeling_reranked import RerankedPolicy

    out = Path(out)
    RerankedPolicy(RerankedConfig(**fields)).save_pretrained(out)
    return out


def _wrap(args) -> int:
    out = save_reranked(args.out, base_policy_path=args.base, scorer_path=args.scorer, num_candidates=args.n,
                        robot=args.robot, feasibility=not args.no_feasibility, abstain=args.abstain,
                        threshold=args.threshold, device="cpu",
                        **({} if args.consensus_weight is None else {"consensus_weight": args.consensus_weight}))
    print(f"saved the reranked policy to {out}/ (base/ and scorer/ inside: move or push it as it is); evaluate it with"
          f"\n  HF_HUB_OFFLINE=1 lerobot-eval --policy.path={out} --env.type=tabletop --env.episode_length=400 "
          "--seed=0 --eval.n_episodes=20 --eval.batch_size=1")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("lerobot-wrap", help="save a saved LeRobot policy + a scorer as one portable `reranked` "
                              "policy folder for lerobot-eval --policy.path")
    p.add_argument("--base", required=True,
                   help="the base policy's folder (a lerobot-train checkpoint's pretrained_model)")
    p.add_argument("--scorer", default=None, help="PMAP scorer checkpoint folder (default: the shipped scorer)")
    p.add_argument("--out", required=True, help="output folder (the base and the scorer are copied into it)")
    p.add_argument("--n", type=int, default=16, help="candidate trajectories per decision")
    p.add_argument("--robot", default="panda", help="robot config name (configs/robots/<name>.yaml)")
    p.add_argument("--abstain", action="store_true",
                   help="hold still when the best calibrated p(aligned) is below --threshold (default: always execute "
                        "the best feasible candidate)")
    p.add_argument("--threshold", type=float, default=0.5, help="p(aligned) threshold in [0, 1] of --abstain")
    p.add_argument("--consensus-weight", type=float, default=None,
                   help="weight of the consensus term (default: the policy config's, 0: PMAP scores alone rank the "
                        "feasible candidates)")
    p.add_argument("--no-feasibility", action="store_true", help="skip the feasibility filter (an ablation)")
    p.set_defaults(func=_wrap)
