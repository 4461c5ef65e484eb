# Without the intent heads (model.attributes.intent: false): the scorer shipped before this one's recipe, the same
# data and seed; an overlay on the full model's config.
model:
  attributes: {intent: false}
