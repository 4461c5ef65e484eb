# The attribute heads learn from the object whose centre projects nearest the glimpse centre, "none" beyond half
# a window (model.attributes.glimpse_targets: nearest), instead of from glimpses on an object's footprint: the
# same data and seed; an overlay on the full model's config.
model:
  attributes: {glimpse_targets: nearest}
