#!/usr/bin/env bash
# Evaluate a saved LeRobot policy reranked by this project with LeRobot's own CLI, offline: the README's command
# (seeds from 0: the shipped base's demonstrations used seeds >= 1000, lerobot-eval's default 1000 among them).
#
#   bash scripts/lerobot/eval.sh BASE_POLICY_DIR [SCORER_CKPT] [N_EPISODES] [extra lerobot-eval flags...]
#
# The same run from a saved reranked policy (reranker lerobot-wrap --base ... --out DIR):
#   lerobot-eval --policy.path=DIR --env.type=tabletop --env.episode_length=400 --seed=0 ...
set -euo pipefail
cd "$(dirname "$0")/../.."
BASE=$1
SCORER=${2:-reranker/checkpoints/default}
EPISODES=${3:-20}
export HF_HUB_OFFLINE=1
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
exec .venv/bin/lerobot-eval \
  --policy.type=reranked --policy.base_policy_path="$BASE" --policy.scorer_path="$SCORER" \
  --policy.num_candidates=16 --env.type=tabletop --env.task=TabletopPanda-PickUp-v0 --env.episode_length=400 \
  --seed=0 --eval.n_episodes="$EPISODES" --eval.batch_size=1 \
  --output_dir=outputs/lerobot/eval_reranked "${@:4}"
