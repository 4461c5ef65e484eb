# The glimpse's colour read pixel by pixel (model.attributes.glimpse_colour: pixels), with the category nouns and
# the heads trained on their own targets alone, instead of a CNN over the window: the same data and seed; an
# overlay on the full model's config (reranker model-ablations --full). Not shipped: see
# benchmarks/results/grounding_options.md.
model:
  attributes: {text_category: words, glimpse_colour: pixels, head_gradients: own}
