# The shipped recipe (16 epochs) with the workspace channels (model.mtf.workspace: per waypoint, how far the TCP is
# below the table top and beyond the arm's reach; not in the paper; configs/scorer/workspace.yaml is the same over 8
# epochs). Why: over 8 epochs the channels lifted the classifier on three seeds (test / held-out templates / held-out
# objects 84.8 / 79.9 / 84.0 -> 86.1 / 82.5 / 85.3%, val 81.6 -> 84.1%) through the two geometric failure families
# (beyond the reach 57-59 -> 86-97%, through the table 47-59 -> 69-78% right), and the 16 epochs lifted every split on
# their own; not yet measured together. Shipping rule, set before any of its seeds was trained: it replaces the
# shipped scorer if its 5-seed mean validation accuracy beats the shipped recipe's 83.4% and feasibility + PMAP alone
# on the tuning episodes (seeds 2,000,000+) is not below the shipped scorer's by more than the noise (5 of 100).
#   reranker build-model --config configs/scorer/workspace_long.yaml --runs runs/build-workspace-long --ship outputs/candidates/workspace_long
base: shipped.yaml
model:
  mtf:
    workspace: {enabled: true}
