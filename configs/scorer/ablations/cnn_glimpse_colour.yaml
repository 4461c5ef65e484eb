# The glimpse's colour from a small CNN over the window (model.attributes.glimpse_colour: cnn) instead of read
# pixel by pixel: the same data and seed; an overlay on the full model's config.
model:
  attributes: {glimpse_colour: cnn}
