# The scorer shipped in reranker/checkpoints/default, trained on the development dataset
# (configs/dataset/dev.yaml, 1,600 training samples) on a 2-core CPU:
#   reranker scorer-train --config configs/scorer/dev.yaml --out runs/dev
# It departs from the paper's settings where a CPU and a small dataset force it: d' = 256 (slim),
# 112 x 112 images (49 CNN tokens), lr 3e-4 with a cosine decay and 30 epochs instead of 1e-5 for 50
# (at 1e-5 a 1,600-sample run does not leave chance level in 30 epochs). The paper-setting model is
# configs/scorer/default.yaml, to be trained on the paper-size dataset on a GPU.
base: slim.yaml
encoders:
  image_size: [112, 112]
data:
  source: reranker.dataset.pmap:load_split
  options: {root: data/pmap_sim_dev}
train:
  lr: 3.0e-4
  lr_schedule: cosine
  warmup_steps: 50
  epochs: 30
  batch_size: 64
  seed: 0
