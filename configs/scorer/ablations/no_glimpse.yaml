# Without glimpses (model.glimpse off, and with it the attribute heads that read them): the paper's MTF + TCI (on the same data and seed as the full model); an overlay on the full model's config (reranker model-ablations --full, default configs/scorer/shipped.yaml)
model:
  glimpse: {enabled: false}
  attributes: {enabled: false}
