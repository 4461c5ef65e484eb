# The scorer shipped in reranker/checkpoints/default (from 2026-12-12), trained on the hindsight-relabelled
# development dataset (configs/dataset/dev_hindsight.yaml: 4,000 training samples) on a 2-core CPU:
#   reranker build-model --config configs/scorer/dev_hs.yaml
# Departures from the paper's settings, forced by a 2-core CPU and a small dataset: d' = 256 (slim),
# 64 x 64 images through a 3-stage CNN (an 8 x 8 grid of image tokens: with 4 stages the 4 x 4 grid
# was too coarse to tell which object a grasp lands on), lr 3e-4 with a cosine decay over 16 epochs
# instead of a constant 1e-5 for 50.
base: slim.yaml
encoders:
  image_size: [64, 64]
  cnn_channels: [32, 64, 128]
data:
  source: reranker.dataset.pmap:load_split
  options: {root: data/pmap_sim_hs}
train:
  lr: 3.0e-4
  lr_schedule: cosine
  warmup_steps: 50
  epochs: 16
  batch_size: 64
  seed: 0
