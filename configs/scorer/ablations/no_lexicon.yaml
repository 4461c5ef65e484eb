# Without the object lexicon (encoders.lexicon empty: "7up can" is read as written): the same model on the same
# data and seed; an overlay on the full model's config (reranker model-ablations --full, default
# configs/scorer/shipped.yaml)
encoders:
  lexicon: {}
