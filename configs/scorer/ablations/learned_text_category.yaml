# The instruction's category from a learned classifier over its token features (model.attributes.text_category:
# learned) instead of the category nouns' prototypes: the same data and seed; an overlay on the full model's
# config (reranker model-ablations --full, default configs/scorer/shipped.yaml).
model:
  attributes: {text_category: learned}
