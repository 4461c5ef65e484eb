# A narrower variant for CPU-only deployments (d' = 256, d_ff = d', no decoder self-attention): about a
# fifth of the default's FLOPs per candidate. See benchmarks/results/scorer.md.
base: default.yaml
model:
  d_model: 256
  n_heads: 4
  d_ff: 256
  tci: {decoder_self_attention: false}
