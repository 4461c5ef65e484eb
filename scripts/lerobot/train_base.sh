#!/usr/bin/env bash
# Train the base candidate source: a small state-only LeRobot DiffusionPolicy on the scripted-expert
# pick-up demonstrations (5 Hz end-effector waypoints, see reranker/lerobot_data/record.py and
# policies/lerobot_actions.py), offline, on the CPU.
#
#   bash scripts/lerobot/train_base.sh [DATASET_ROOT] [OUTPUT_DIR] [STEPS] [extra lerobot-train flags]
#
# Record the dataset first (4,000 scenes, ~10 min on 2 cores: one recording per core, then merged):
#   .venv/bin/reranker lerobot-record --root outputs/lerobot/ee/part_a --episodes 2000 --seed 1000
#   .venv/bin/reranker lerobot-record --root outputs/lerobot/ee/part_b --episodes 2000 --seed 10000
#   .venv/bin/reranker lerobot-merge --roots outputs/lerobot/ee/part_a outputs/lerobot/ee/part_b --out outputs/lerobot/ee/pickup
#
# The shipped checkpoint reranker/lerobot_data/checkpoints/diffusion_pickup is this script's last checkpoint with
# its defaults (14,000 steps at batch 32, 61 min on 2 cores, ~4 epochs, final loss 0.002).
#
# Choices:
# - Actions are end-effector waypoints (xyz + 6D rotation + gripper), not joint waypoints: the grasp
#   point is the object's position plus an offset, which a small network learns from object poses;
#   a joint waypoint is that composed with the arm's inverse kinematics. The previous base policy
#   (joint waypoints, 300 scenes, horizon 16) succeeded on 6/10 of its training scenes and 0/10 unseen ones.
# - Target first: each frame's environment_state has the instruction's object in slot 0 (the recorder's
#   default; reranker_source.json says so). The policy learns "pick up the object in slot 0" and never
#   reads the instruction; at a decision the candidate source deals the scene's objects to the N samples,
#   so the candidates go for every object and the reranker has to find the one the instruction names.
#   In scene order (--scene-order) the target is a hidden choice among 3-6 slots: the same network,
#   trained 6,000 steps on the same 4,000 scenes, put its grasps a median 7.7 cm from every object,
#   the same on seen and unseen scenes (it had learnt the marginal, not to read the object poses; an
#   exploratory run, stopped there and not kept).
# - A 32-frame horizon, 28 frames executed (5.6 s at 5 Hz): one decision is a whole pick-up (the
#   demonstrations are 24-31 frames), so every candidate is a complete trajectory, the kind the PMAP
#   scorer and the feasibility filter were built to judge.
# - x0 ("sample") prediction and DDIM with 10 steps; epsilon prediction was still emitting noise-shaped
#   chunks after 2000 steps here.
# - --policy.drop_n_last_frames=0: LeRobot's Diffusion default (7, = horizon - n_action_steps - n_obs_steps + 1
#   for ITS defaults 16 / 8 / 2) never samples the last 7 frames of an episode as the current frame,
#   1.4 s of a ~27-frame demonstration (the lift and the settle). Padding at an episode's end repeats the
#   last action (= holding still, which is what the expert does), so every frame is kept
#   (tests/test_lerobot_train.py).
# - MIN_MAX normalisation of the state, the object poses and the action.
set -euo pipefail
cd "$(dirname "$0")/../.."
DATA=${1:-outputs/lerobot/ee/pickup}
OUT=${2:-outputs/lerobot/diffusion_pickup_ee}
STEPS=${3:-14000}
export HF_HUB_OFFLINE=1
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}  # more threads than free cores makes torch spin, 10-20x slower here
.venv/bin/lerobot-train \
  --dataset.repo_id=local/tabletop_expert --dataset.root="$DATA" \
  --policy.type=diffusion --policy.device=cpu --policy.push_to_hub=false \
  --policy.n_obs_steps=2 --policy.horizon=32 --policy.n_action_steps=28 --policy.drop_n_last_frames=0 \
  --policy.down_dims="[64,128]" --policy.diffusion_step_embed_dim=64 \
  --policy.noise_scheduler_type=DDIM --policy.num_inference_steps=10 --policy.prediction_type=sample \
  --policy.optimizer_lr=3e-4 --policy.scheduler_warmup_steps=200 \
  --policy.normalization_mapping='{"VISUAL": "MEAN_STD", "STATE": "MIN_MAX", "ENV": "MIN_MAX", "ACTION": "MIN_MAX"}' \
  --batch_size=32 --steps="$STEPS" --save_freq=2000 --log_freq=100 --num_workers=1 \
  --eval_freq=0 --wandb.enable=false --seed=0 --output_dir="$OUT" "${@:4}"
# How the policy reads environment_state (target first or scene order) travels with each checkpoint, so the
# candidate source knows it after the dataset is gone (policies/lerobot_source.py: source_info).
if [ -f "$DATA/reranker_source.json" ]; then
  for d in "$OUT"/checkpoints/*/pretrained_model; do cp "$DATA/reranker_source.json" "$d/"; done
fi
