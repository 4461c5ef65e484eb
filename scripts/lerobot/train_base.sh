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
# --policy.drop_n_last_frames=0: LeRobot's Diffusion default (7, = horizon - n_action_steps - n_obs_steps + 1
# for ITS defaults 16 / 8 / 2) never samples the last 7 frames of an episode as the current frame: 1.4 s of
# a ~27-frame demonstration, the lift and the settle frames, so the policy was never conditioned on a
# lifted object. Padding at an episode's end repeats the last action (= holding still, which is what the
# expert does), so every frame is kept (tests/test_lerobot_train.py).
# The loss is an MSE in MIN_MAX-normalised units: joint 7 spans 4.6 rad, so loss 0.004 still meant a
# 0.12 rad mean max-joint open-loop error on the training frames (0.05 rad at loss 0.001).
# The shipped checkpoint reranker/lerobot_data/checkpoints/diffusion_pickup was made in three runs. First this
# command with the LeRobot default drop_n_last_frames=7 (2500 steps, 12 min here) resumed to 5000 steps
# (another 13 min, final loss 0.004):
#   .venv/bin/lerobot-train --config_path=outputs/lerobot/diffusion_pickup/checkpoints/last/pretrained_model/train_config.json \
#     --resume=true --steps=5000 --save_freq=1250
# then fine-tuned from it with every frame kept, 5000 steps (17 min, loss 0.001):
#   .venv/bin/lerobot-train --policy.path=outputs/lerobot/diffusion_pickup/checkpoints/last/pretrained_model \
#     --dataset.repo_id=local/tabletop_expert --dataset.root=outputs/lerobot/pickup_expert \
#     --policy.device=cpu --policy.push_to_hub=false --policy.drop_n_last_frames=0 \
#     --policy.optimizer_lr=2e-4 --policy.scheduler_warmup_steps=100 --batch_size=32 --steps=5000 \
#     --save_freq=1250 --log_freq=100 --num_workers=1 --eval_freq=0 --wandb.enable=false --seed=1 \
#     --output_dir=outputs/lerobot/diffusion_pickup_ft
# and the same from that with --policy.optimizer_lr=1e-4 --policy.scheduler_warmup_steps=50 --steps=3000
# --save_freq=1500 --seed=2 --output_dir=outputs/lerobot/diffusion_pickup_ft2 (10 min, final loss 0.001): its
# last checkpoint is the shipped one. Against the first run's: the open-loop error on the training frames
# halves (0.12 -> 0.05 rad mean max-joint error) and, alone (N = 1), it succeeds on 6/10 of its training
# seeds 1000-1009 (was 0/10), but it is still 0/10 on the unseen test seeds 0-9, alone and reranked
# (N = 16): 300 scenes are too few to generalise from object poses to accurate joint waypoints.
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
  --policy.n_obs_steps=2 --policy.horizon=16 --policy.n_action_steps=12 --policy.drop_n_last_frames=0 \
  --policy.down_dims="[32,64]" --policy.diffusion_step_embed_dim=32 \
  --policy.noise_scheduler_type=DDIM --policy.num_inference_steps=10 --policy.prediction_type=sample \
  --policy.optimizer_lr=3e-4 --policy.scheduler_warmup_steps=100 \
  --policy.normalization_mapping='{"VISUAL": "MEAN_STD", "STATE": "MIN_MAX", "ENV": "MIN_MAX", "ACTION": "MIN_MAX"}' \
  --batch_size=32 --steps="$STEPS" --save_freq=1250 --log_freq=100 --num_workers=1 \
  --eval_freq=0 --wandb.enable=false --seed=0 --output_dir="$OUT" "${@:4}"
