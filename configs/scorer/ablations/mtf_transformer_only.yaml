# Table 3 (iii) transformer only; an overlay on the full model's config (reranker model-ablations --full, default configs/scorer/shipped.yaml)
model:
  mtf: {use_s4: false, use_transformer: true}
