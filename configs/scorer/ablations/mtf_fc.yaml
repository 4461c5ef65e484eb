# Table 3 (iv) neither S4 nor transformer, a fully connected layer; an overlay on the full model's config (reranker model-ablations --full, default configs/scorer/shipped.yaml)
model:
  mtf: {use_s4: false, use_transformer: false}
