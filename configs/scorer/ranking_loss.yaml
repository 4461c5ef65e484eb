# The shipped recipe plus a pairwise ranking loss between the aligned and misaligned samples of one decision
# (train.ranking_weight: 1.0; a scene and an instruction, the dataset's ranking_groups), added to the
# cross-entropy. Not shipped (seed 0: held-out grounding up, pipeline down; benchmarks/results/grounding_options.md):
#   reranker build-model --config configs/scorer/ranking_loss.yaml --seeds 0 --runs runs/build-ranking --ship outputs/candidates/ranking
base: shipped.yaml
train:
  ranking_weight: 1.0
