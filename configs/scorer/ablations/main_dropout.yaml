# contact_keyframe.yaml with the main path's logits dropped for 30% of the training samples
# (model.attributes.main_dropout), so that the gate learns to decide alone: the same data and seed; an overlay on
# the full model's config (reranker model-ablations --full).
model:
  glimpse: {keyframes: [contact, release, end]}
  attributes: {keyframe: contact, glimpse_targets: footprint, glimpse_colour: pixels, text_category: words,
               main_dropout: 0.3}
