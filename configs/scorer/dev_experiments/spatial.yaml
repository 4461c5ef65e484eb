# dev_hs.yaml + the table-plane positional encoding (model.spatial). Measured 2026-12-12 (seed 0, 16 epochs):
# best val accuracy 0.667, within-scene pairwise 0.79 (dev_hs: 0.69 / 0.81): no gain.
#   reranker scorer-train --config configs/scorer/dev_experiments/spatial.yaml --out runs/exp_spatial
#   python benchmarks/diagnose_scorer.py --checkpoint runs/exp_spatial/best
base: ../dev_hs.yaml
model:
  spatial: {enabled: true}
