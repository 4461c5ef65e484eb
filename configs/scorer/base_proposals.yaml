# The shipped recipe trained on the simulated dataset plus the LeRobot base policy's own proposals, executed and
# labelled (reranker generate-proposals: 300 pick-up scenes x 16 proposals, each under its scene's instruction
# and one other; seeds disjoint from the LeRobot evaluation's):
#   reranker generate-proposals --config configs/dataset/base_proposals.yaml --out data/base_proposals
#   reranker build-model --config configs/scorer/base_proposals.yaml --seeds 0 --runs runs/build-proposals
base: shipped.yaml
data:
  source: reranker.dataset.pmap:load_split
  options: {root: data/pmap_sim, extra_train: [data/base_proposals]}
