# shipped.yaml (the default-size data) + table-plane positions (model.spatial) + instruction-pointing heads
# (model.grounding) + object-identity heads on the image and text tokens (model.identity).
#   reranker scorer-train --config configs/scorer/experiments/identity.yaml --out runs/exp_identity
#   python benchmarks/diagnose_scorer.py --checkpoint runs/exp_identity/best
#   reranker ablate --config configs/ablations/strategy.yaml --episodes 40 --strategies scorer,reranker \
#     --consensus-weight 0 --checkpoint full=runs/model_ablations_default/full/best \
#     --checkpoint identity=runs/exp_identity/best --out outputs/ablations/identity_vs_full
# Measured 2026-12-12 (seed 0, 8 epochs, 2-core CPU; against shipped.yaml trained the same way on the same
# data, runs/model_ablations_default/full): best val accuracy 0.779 (0.756), val within-scene pairwise
# 0.895; the image-token head names the object under a token 72% of the time on val (12 classes), the text
# head the instruction's target 71% (referring expressions name attributes, not objects); mean p(aligned)
# of wrong-object grasps 0.48 (0.59 for the shipped model). Shuffling the images still leaves the accuracy
# at 0.779 (mean |dp| 0.13). Pipeline, N = 16, 40 episodes, no consensus term: PMAP alone 60.0% (42.5%),
# feasibility + PMAP 62.5% (52.5%); on the same episodes the first candidate gets 60.0%, a random one 47.5%,
# the filter alone 70.0% and the oracle 97.5%: the identity heads help the scorer, not yet the filter.
base: ../shipped.yaml
model:
  spatial: {enabled: true}
  grounding: {enabled: true, weight: 1.0}
  identity: {enabled: true, weight: 1.0}
