#!/usr/bin/env bash
# Train the base candidate source: a small state-only LeRobot DiffusionPolicy on the scripted-expert
# pick-up demonstrations (5 Hz joint waypoints, see reranker/lerobot_data/record.py), offline, on the CPU.
#
#   bash scripts/lerobot/train_base.sh [DATASET_ROOT] [OUTPUT_DIR] [STEPS]
#
# Record the dataset first:  .venv/bin/reranker lerobot-record --root outputs/lerobot/pickup_expert --episodes 300
# The policy is not conditioned on the instruction: it sees the joints and every object's pose, so on
# scenes with several graspable objects its samples go to different objects.
set -euo pipefail
cd "$(dirname "$0")/../.."
DATA=${1:-outputs/lerobot/pickup_expert}
OUT=${2:-outputs/lerobot/diffusion_pickup}
STEPS=${3:-2000}
export HF_HUB_OFFLINE=1
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}  # more threads than free cores makes torch spin, 10-20x slower here
exec .venv/bin/lerobot-train \
  --dataset.repo_id=local/tabletop_expert --dataset.root="$DATA" \
  --policy.type=diffusion --policy.device=cpu --policy.push_to_hub=false \
  --policy.n_obs_steps=2 --policy.horizon=32 --policy.n_action_steps=24 \
  --policy.down_dims="[32,64]" --policy.diffusion_step_embed_dim=32 \
  --policy.noise_scheduler_type=DDIM --policy.num_inference_steps=10 \
  --policy.normalization_mapping='{"VISUAL": "MEAN_STD", "STATE": "MIN_MAX", "ENV": "MIN_MAX", "ACTION": "MIN_MAX"}' \
  --batch_size=32 --steps="$STEPS" --save_freq=1000 --log_freq=100 --num_workers=1 \
  --eval_freq=0 --wandb.enable=false --seed=0 --output_dir="$OUT" "${@:4}"
