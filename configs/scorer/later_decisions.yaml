# The shipped recipe trained as well on configs/dataset/base_proposals_later.yaml: 300 more scenes of the LeRobot
# base policy's proposals, half of them decided after a wrong first pick (one proposal for another object than
# the instruction's executed from the reset), the state from which the reranked policy decides again.
#   reranker generate-proposals --config configs/dataset/base_proposals_later.yaml --out data/base_proposals_later
#   reranker build-model --config configs/scorer/later_decisions.yaml --runs runs/build-later
base: shipped.yaml
data:
  options: {root: data/pmap_sim, extra_train: [data/base_proposals, data/base_proposals_later]}
