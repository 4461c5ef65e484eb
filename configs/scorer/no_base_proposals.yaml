# The shipped recipe trained on the simulated dataset alone, without the LeRobot base policy's proposals
# (no data.options.extra_train): the scorer shipped before the proposals were added (LeRobot base reranked at
# N = 16 65% of 60, the winner for the instruction's object 47%; benchmarks/results/grounding_options.md):
#   reranker build-model --config configs/scorer/no_base_proposals.yaml --seeds 0 1 2 3 4 --runs runs/build-narrowrank
base: shipped.yaml
data:
  options: {root: data/pmap_sim}  # the options replace the base's whole: no extra_train
model:
  attributes: {intent: false}  # measured before the intent heads were shipped
train:
  epochs: 8  # measured before the 16-epoch schedule was shipped (eight_epochs.yaml)
