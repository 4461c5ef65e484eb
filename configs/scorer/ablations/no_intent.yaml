# Without the intent heads (model.attributes.intent: false): the recipe of the scorer shipped two before this one (which
# was trained over 8 epochs), the same data and seed; an overlay on the full model's config.
model:
  attributes: {intent: false}
