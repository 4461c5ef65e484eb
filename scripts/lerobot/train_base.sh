#!/usr/bin/env bash
# Train the base candidate source: a small state-only LeRobot DiffusionPolicy on the scripted-expert
# pick-up demonstrations (5 Hz joint waypoints, see reranker/lerobot_data/record.py), offline, on the CPU.
#
#   bash scripts/lerobot/train_base.sh [DATASET_ROOT] [OUTPUT_DIR] [STEPS]
#
# Record the dataset first:  .venv/bin/reranker lerobot-record --root outputs/lerobot/pickup_expert --episodes 300
# Choices for minutes of CPU training: a 16-frame horizon (12 waypoints = 2.4 s are executed per decision),
# x0 ("sample") prediction, lr 3e-4 with a 100-step warm-up; epsilon prediction with a 32-frame horizon
# was still emitting noise-shaped chunks after 2000 steps (loss 0.17).
# The shipped checkpoint reranker/lerobot_data/checkpoints/diffusion_pickup is this command (2500 steps,
# 12 min here) resumed to 5000 steps (another 13 min, final loss 0.004):
#   .venv/bin/lerobot-train --config_path=outputs/lerobot/diffusion_pickup/checkpoints/last/pretrained_model/train_config.json \
#     --resume=true --steps=5000 --save_freq=1250
# The policy is not conditioned on the instruction: it sees the joints and every object's pose, so on
# scenes with several graspable objects its samples go to different objects.
set -euo pipefail
cd "$(dirname "$0")/../.."
DATA=${1:-outputs/lerobot/pickup_expert}
OUT=${2:-outputs/lerobot/diffusion_pickup}
STEPS=${3:-2500}
export HF_HUB_OFFLINE=1
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}  # more threads than free cores makes torch spin, 10-20x slower here
exec .venv/bin/lerobot-train \
  --dataset.repo_id=local/tabletop_expert --dataset.root="$DATA" \
  --policy.type=diffusion --policy.device=cpu --policy.push_to_hub=false \
  --policy.n_obs_steps=2 --policy.horizon=16 --policy.n_action_steps=12 \
  --policy.down_dims="[32,64]" --policy.diffusion_step_embed_dim=32 \
  --policy.noise_scheduler_type=DDIM --policy.num_inference_steps=10 --policy.prediction_type=sample \
  --policy.optimizer_lr=3e-4 --policy.scheduler_warmup_steps=100 \
  --policy.normalization_mapping='{"VISUAL": "MEAN_STD", "STATE": "MIN_MAX", "ENV": "MIN_MAX", "ACTION": "MIN_MAX"}' \
  --batch_size=32 --steps="$STEPS" --save_freq=1250 --log_freq=100 --num_workers=1 \
  --eval_freq=0 --wandb.enable=false --seed=0 --output_dir="$OUT" "${@:4}"
