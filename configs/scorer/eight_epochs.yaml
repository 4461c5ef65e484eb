# The scorer shipped before this one: the shipped recipe over 8 epochs of the cosine schedule instead of 16 (its 5
# seeds: benchmarks/results/grounding_options.md; the recipe the experiments beside it were measured with).
#   reranker build-model --config configs/scorer/eight_epochs.yaml --seeds 0 1 2 3 4 --runs runs/build-shipped
base: shipped.yaml
train:
  epochs: 8
