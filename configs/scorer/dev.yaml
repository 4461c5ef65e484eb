# The first development scorer (shipped until 2026-12-12, before hindsight relabelling; now superseded by dev_hs.yaml),
# trained on configs/dataset/dev.yaml (1,600 training samples) on a 2-core CPU:
#   reranker scorer-train --config configs/scorer/dev.yaml --out runs/dev
# It departs from the paper's settings where a 2-core CPU and a small dataset force it: d' = 256 (slim),
# 64 x 64 images (16 CNN tokens; a training step at 112 x 112 costs 3.3 s, 60% of it in the CNN),
# lr 3e-4 with a cosine decay over 12 epochs instead of a constant 1e-5 for 50 (a 1,600-sample run
# at 1e-5 has only 500 steps). The paper-setting model is configs/scorer/default.yaml, to be trained
# on the paper-size dataset on a GPU.
base: slim.yaml
encoders:
  image_size: [64, 64]
data:
  source: reranker.dataset.pmap:load_split
  options: {root: data/pmap_sim_dev}
train:
  lr: 3.0e-4
  lr_schedule: cosine
  warmup_steps: 50
  epochs: 12
  batch_size: 64
  seed: 0
