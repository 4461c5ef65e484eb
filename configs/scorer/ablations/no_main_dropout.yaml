# The logits always the sum of Eq. 10's and the gated agreement (model.attributes.main_dropout: 0), instead of the
# gate's alone for 30% of the training samples: the same data and seed; an overlay on the full model's config.
model:
  attributes: {main_dropout: 0.0}
