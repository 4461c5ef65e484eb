"""The model card of a saved ``reranked`` policy (``RerankedPolicy.save_pretrained``, ``reranker lerobot-wrap``)."""

from __future__ import annotations

from pathlib import Path

from reranker.hub import card, strip_front_matter

SEEDS_NOTE = ("Evaluate on seeds from 0 (`--seed=0`): the shipped base policy's demonstrations used seeds >= 1000, "
              "and lerobot-eval's default `--seed=1000` is one of those training scenes.")


def _title(readme: Path) -> str:
    """The first heading of a card, or ''."""
    if not readme.is_file():
        return ""
    for line in strip_front_matter(readme.read_text()).splitlines():
        if line.startswith("# "):
            return line[2:].strip()
    return ""


def reranked_card(policy, ref: str) -> str:
    """YAML metadata (library lerobot, pipeline robotics, tags), what the policy does, how to evaluate it."""
    cfg, base = policy.config, policy.base.config
    scorer = Path(cfg.scorer_path)
    scorer_title = _title(scorer / "README.md") or scorer.name
    abstain = (f"on: below p(aligned) {cfg.threshold:g} the robot holds still for {cfg.abstain_hold_steps} steps"
               if cfg.abstain else "off: the best feasible candidate is always executed")
    action_shape = tuple(base.output_features["action"].shape)
    consensus = (f"plus a consensus term (weight {cfg.consensus_weight:g})" if cfg.consensus_weight > 0 else
                 "alone (no consensus term)")
    body = f"""# Reranked policy: {base.type} + PMAP reranker

A LeRobot policy of type `reranked` (plugin `lerobot_policy_reranker`). At each decision the base policy proposes
{cfg.num_candidates} candidate trajectories; the reranker drops those the `{cfg.robot}` cannot execute (Pinocchio + coal
feasibility filter: {"on" if cfg.feasibility else "off"}), ranks the rest by the PMAP scorer's calibrated p(aligned)
{consensus}, times the winner with Ruckig and executes it.

| part | folder | what |
|---|---|---|
| base policy | `base/` | LeRobot `{base.type}`, {base.n_obs_steps} observation step(s), action {action_shape} |
| scorer | `scorer/` | {scorer_title} |

Abstention: {abstain}.

## Evaluate

```bash
pip install lerobot_policy_reranker  # registers the policy type `reranked` and the env `tabletop`
HF_HUB_OFFLINE=1 lerobot-eval --policy.path={ref} --env.type=tabletop --env.task=TabletopPanda-PickUp-v0 \\
  --env.episode_length=400 --seed=0 --eval.n_episodes=20 --eval.batch_size=1
```

{SEEDS_NOTE}
"""
    tags = ["robotics", "lerobot", "reranked", base.type, "trajectory-reranking"]
    return card(body, tags=tags, library_name="lerobot")
