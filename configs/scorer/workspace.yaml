# The shipped recipe with the workspace channels (model.mtf.workspace: per waypoint, how far the TCP is below the
# table top and beyond the arm's reach; not in the paper). Why: the shipped scorer ranks a path that dips 2-5 cm
# through the table, or bulges 0.15-0.4 m beyond the reach, at a mean p(aligned) of 0.39 / 0.33 on the test split
# (53% / 59% right; benchmarks/diagnose_scorer.py), its main path hardly telling them from the expert's
# (logit difference +0.4 / +0.5 against +1.3): every other feature of the input is relative to the scene.
#   reranker build-model --config configs/scorer/workspace.yaml --seeds 0 --runs runs/build-workspace --ship outputs/candidates/workspace
base: shipped.yaml
model:
  mtf:
    workspace: {enabled: true}
train:
  epochs: 8  # measured before the 16-epoch schedule was shipped (eight_epochs.yaml)
