# The scorer shipped in reranker/checkpoints/default: PMAP (MTF + TCI) with glimpses (model.glimpse: the
# waypoints where the gripper closes and opens, and the last one, projected with the head camera into the
# 224 x 224 input image; a 27-pixel window around each becomes a token beside MTF's sub-trajectory tokens)
# and attribute heads (model.attributes: the colour and category under the grasp glimpse and of the
# instruction's target, their agreement added to the logits through a gate that starts at zero; in training
# the main path sees each image with its colour channels permuted, so colour enters only through the heads),
# trained on the default-size simulated dataset (configs/dataset/default.yaml: hindsight relabels, image
# twins, same-category scenes) on a 2-core CPU:
#   reranker generate-dataset --config configs/dataset/default.yaml --out data/pmap_sim
#   reranker build-model --config configs/scorer/shipped.yaml --runs runs/build-shipped
# Departures from the paper's settings (configs/scorer/default.yaml), forced by a 2-core CPU: d' = 256
# (slim.yaml), the image encoder's input 64 x 64 through a 3-stage CNN (an 8 x 8 grid of image tokens), lr
# 3e-4 with a cosine decay over 8 epochs instead of a constant 1e-5 for 50 epochs. Without the colour
# permutation: ablations/no_colour_invariant.yaml; without the attribute heads: ablations/no_attributes.yaml; the paper's configuration
# without glimpses: configs/scorer/ablations/no_glimpse.yaml (the "no glimpses" row). The object lexicon
# (encoders.lexicon: "7up can" is read as "green 7up can") and the instruction's colour read from the colour
# words (model.attributes.text_colour: words; ablations/learned_text_colour.yaml) are not in the paper either.
# Options tried on top of it and not shipped (same data and seed; grounding figures in
# benchmarks/results/grounding_options.md): ablations/text_category_words.yaml, pixel_glimpse_colour.yaml,
# own_head_gradients.yaml.
base: slim.yaml
model:
  glimpse:
    enabled: true
    keyframes: [grasp, release, end]
    source_size: [224, 224]
    crop_frac: 0.12
    patch_px: 24
    channels: [32, 64, 128]
  attributes:
    enabled: true
    colour_invariant: true  # colour reaches the classifier only through the attribute heads (training)
    text_colour: words  # the instruction's colour from the colour words' own token features (attributes.py)
encoders:
  image_size: [64, 64]
  # The tabletop catalogue's objects whose names do not say their colour (envs/tabletop/catalogue.py;
  # tests/test_lexicon.py checks the two agree). Without it: ablations/no_lexicon.yaml.
  lexicon:
    7up can: green 7up can
    coke can: red coke can
    pepsi can: blue pepsi can
    water bottle: clear water bottle
    apple: red apple
    lime: green lime
  cnn_channels: [32, 64, 128]
data:
  source: reranker.dataset.pmap:load_split
  options: {root: data/pmap_sim}
train:
  lr: 3.0e-4
  lr_schedule: cosine
  warmup_steps: 50
  epochs: 8
  batch_size: 64
  seed: 0
