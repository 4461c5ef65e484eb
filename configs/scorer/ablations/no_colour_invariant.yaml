# Attribute heads without the colour permutation (model.attributes.colour_invariant off: the main path sees true colours, the colour head reads the glimpse token); same data and seed as the full model; an overlay on the full model's config (reranker model-ablations --full, default configs/scorer/shipped.yaml)
model:
  attributes: {colour_invariant: false}
