# The previous width: d' = 256 (slim.yaml) and the glimpse CNN at 32-64-128 channels, 2.8x the shipped model's
# arithmetic per candidate (benchmarks/flops_scorer.py): the same data and seed; an overlay on the full model's
# config.
model:
  d_model: 256
  d_ff: 256
  glimpse: {channels: [32, 64, 128]}
