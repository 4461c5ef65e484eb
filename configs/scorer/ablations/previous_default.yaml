# The scorer shipped three before the current one (without the intent heads too): d' = 256, the glimpse CNN at 32-64-128 channels, the glimpse at the
# first closed waypoint, the heads on the nearest object's centre, the glimpse colour from a CNN, the
# instruction's category from a learned classifier, no main-path dropout: the same data and seed; an overlay on
# the full model's config.
model:
  d_model: 256
  d_ff: 256
  glimpse: {keyframes: [grasp, release, end], channels: [32, 64, 128]}
  attributes: {keyframe: grasp, text_category: learned, glimpse_colour: cnn, glimpse_targets: nearest,
               main_dropout: 0.0, intent: false}
