# Tried, not shipped (benchmarks/results/grounding_options.md): the shipped recipe trained as well on
# configs/dataset/base_proposals_later.yaml: 300 more scenes of the LeRobot
# base policy's proposals, half of them decided after a wrong first pick (one proposal for another object than
# the instruction's executed from the reset), the state from which the reranked policy decides again.
#   reranker generate-proposals --config configs/dataset/base_proposals_later.yaml --out data/base_proposals_later
#   reranker build-model --config configs/scorer/later_decisions.yaml --seeds 0 --runs runs/build-later --ship outputs/candidates/later
# Seed 0: grounding top-1 98.5 / 96.0 / 95.0%, same-category pairwise 97.2 / 93.5 / 92.0%, test 82.3%, feasibility +
# PMAP alone 82 of 100; but LeRobot reranked 82% (49/60) against the shipped scorer's 90% (54/60), later decisions
# still for another object (10 of 13).
base: shipped.yaml
data:
  options: {root: data/pmap_sim, extra_train: [data/base_proposals, data/base_proposals_later]}
model:
  attributes: {intent: false}  # measured before the intent heads were shipped
train:
  epochs: 8  # measured before the 16-epoch schedule was shipped (eight_epochs.yaml)
