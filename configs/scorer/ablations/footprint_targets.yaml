# The heads learn an object only from glimpses on its footprint, and "none" only where no object reaches into
# the window (model.attributes.glimpse_targets: footprint; the windows in between are ignored), instead of the
# nearest object's centre within half a window: the same data and seed; an overlay on the full model's config
# (reranker model-ablations --full).
model:
  attributes: {glimpse_targets: footprint}
