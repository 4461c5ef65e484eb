# The scorer shipped in reranker/checkpoints/default, trained on the default-size simulated dataset
# (configs/dataset/default.yaml: 11,915 hindsight-relabelled training samples, SP-RT-1-Traj's size) on a
# 2-core CPU:
#   reranker generate-dataset --config configs/dataset/default.yaml --out data/pmap_sim
#   reranker build-model --config configs/scorer/shipped.yaml --runs runs/build-shipped
# Departures from the paper's settings (configs/scorer/default.yaml), forced by a 2-core CPU: d' = 256
# (slim.yaml), 64 x 64 images through a 3-stage CNN (an 8 x 8 grid of image tokens), lr 3e-4 with a cosine
# decay over 8 epochs (1,490 steps) instead of a constant 1e-5 for 50 epochs.
base: dev_hs.yaml
data:
  source: reranker.dataset.pmap:load_split
  options: {root: data/pmap_sim}
train:
  epochs: 8
