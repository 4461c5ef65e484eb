# The attribute heads trained by their own cross-entropies alone (model.attributes.head_gradients: own: the
# agreement reads them detached), with the category nouns, instead of also by the classifier's loss: the same
# data and seed; an overlay on the full model's config (reranker model-ablations --full).
model:
  attributes: {text_category: words, head_gradients: own}
