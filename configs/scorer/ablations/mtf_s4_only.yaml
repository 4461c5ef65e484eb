# Table 3 (ii) S4 only; an overlay on the full model's config (reranker model-ablations --full, default configs/scorer/shipped.yaml)
model:
  mtf: {use_s4: true, use_transformer: false}
