# dev_hs.yaml + table-plane positions + instruction-pointing heads (model.grounding, token cross-entropy).
# Measured 2026-12-12 (seed 0, 16 epochs): val accuracy 0.667, within-scene pairwise 0.79, median pointing
# error 8.9 cm (mean object distance 20.9 cm): the pointer learns a little, the ranking does not improve.
#   reranker scorer-train --config configs/scorer/dev_experiments/grounding.yaml --out runs/exp_grounding
#   python benchmarks/diagnose_scorer.py --checkpoint runs/exp_grounding/last
base: ../dev_hs.yaml
model:
  spatial: {enabled: true}
  grounding: {enabled: true, weight: 1.0}
