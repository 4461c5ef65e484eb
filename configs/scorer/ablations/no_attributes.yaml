# Without the attribute heads (model.attributes off): glimpses only (on the same data and seed as the full model); an overlay on the full model's config (reranker model-ablations --full, default configs/scorer/shipped.yaml)
model:
  attributes: {enabled: false}
