# The instruction's category named from the category nouns' prototypes (model.attributes.text_category: words;
# attributes.category_words) instead of a learned classifier: the same data and seed; an overlay on the full
# model's config (reranker model-ablations --full, default configs/scorer/shipped.yaml). Not shipped: see
# benchmarks/results/grounding_options.md.
model:
  attributes: {text_category: words}
