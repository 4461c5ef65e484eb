# The attribute heads' glimpse at where the closed gripper acts (model.glimpse.keyframes: contact, glimpse.py's
# contact_span: the grasp, or the middle of a push's lowest stretch) instead of the first closed waypoint (a
# push closes the fingers in the air), with footprint targets, the glimpse's colour read pixel by pixel and the
# category nouns (footprint_pixel_colour.yaml): the same data and seed; an overlay on the full model's config
# (reranker model-ablations --full).
model:
  glimpse: {keyframes: [contact, release, end]}
  attributes: {keyframe: contact, glimpse_targets: footprint, glimpse_colour: pixels, text_category: words}
