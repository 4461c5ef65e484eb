# Footprint targets (footprint_targets.yaml) with the glimpse's colour read pixel by pixel and the category
# nouns (pixel_glimpse_colour.yaml without head_gradients: own): the same data and seed; an overlay on the full
# model's config (reranker model-ablations --full).
model:
  attributes: {glimpse_targets: footprint, glimpse_colour: pixels, text_category: words}
