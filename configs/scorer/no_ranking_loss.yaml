# The shipped recipe without the ranking loss (train.ranking_weight: 0, the cross-entropy alone) and without the
# base policy's proposals (they came later; no data.options.extra_train): the scorer shipped for one commit
# before the ranking loss was measured on the LeRobot base policy (seed 0: feasibility + PMAP alone 84 of 100 in
# the strategy study, against 77 with the loss; LeRobot reranked 42% against 65%;
# benchmarks/results/grounding_options.md):
#   reranker build-model --config configs/scorer/no_ranking_loss.yaml --seeds 0 --runs runs/build-narrow --ship outputs/candidates/narrow
base: shipped.yaml
train:
  ranking_weight: 0.0
  epochs: 8  # measured before the 16-epoch schedule was shipped (eight_epochs.yaml)
data:
  options: {root: data/pmap_sim}  # the options replace the base's whole: no extra_train
model:
  attributes: {intent: false}  # measured before the intent heads were shipped
