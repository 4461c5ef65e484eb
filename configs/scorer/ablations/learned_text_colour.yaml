# The instruction's colour named by a learned classifier on the pooled tokens (model.attributes.text_colour:
# learned) instead of the colour words' prototypes: the same data and seed; an overlay on the full model's config
# (reranker model-ablations --full, default configs/scorer/shipped.yaml)
model:
  attributes: {text_colour: learned}
