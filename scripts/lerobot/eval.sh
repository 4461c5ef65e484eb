#!/usr/bin/env bash
# Evaluate a saved LeRobot policy reranked by this project with LeRobot's own CLI, offline.
#
#   bash scripts/lerobot/eval.sh BASE_POLICY_DIR SCORER_CKPT [N_EPISODES] [extra lerobot-eval flags...]
#
# The same run from a saved reranked policy (reranker lerobot-wrap --base ... --scorer ... --out DIR):
#   lerobot-eval --policy.path=DIR --env.type=tabletop --env.discover_packages_path=envs ...
set -euo pipefail
cd "$(dirname "$0")/../.."
BASE=$1
SCORER=$2
EPISODES=${3:-10}
export HF_HUB_OFFLINE=1
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
exec .venv/bin/lerobot-eval \
  --policy.type=reranked --policy.base_policy_path="$BASE" --policy.scorer_path="$SCORER" \
  --policy.num_candidates=16 --policy.device=cpu \
  --env.type=tabletop --env.discover_packages_path=envs --env.task=TabletopPanda-PickUp-v0 \
  --eval.n_episodes="$EPISODES" --eval.batch_size=1 --seed=0 \
  --output_dir=outputs/lerobot/eval_reranked "${@:4}"
