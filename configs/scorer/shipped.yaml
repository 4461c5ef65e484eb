# The scorer shipped in reranker/checkpoints/default: PMAP (MTF + TCI) with glimpses (model.glimpse: the
# waypoints where the closed gripper acts and where it opens, and the last one, projected with the head camera
# into the 224 x 224 input image; a 27-pixel window around each becomes a token beside MTF's sub-trajectory
# tokens) and attribute heads (model.attributes: the colour and category under the contact glimpse and of the
# instruction's target, their agreement added to the logits through a gate that starts at zero; in training the
# main path sees each image with its colour channels permuted, so colour enters only through the heads, and for
# 30% of the samples the logits are the gate's alone; a ranking loss within each decision beside the
# cross-entropy; intent heads: the instruction's task family and push direction named from its words and the
# trajectory's from its own MTF tokens, their agreement added through a gate of its own), trained on the default-size
# simulated dataset
# (configs/dataset/default.yaml: hindsight relabels, image twins, same-category scenes) plus the shipped LeRobot
# base policy's own proposals, executed and labelled (configs/dataset/base_proposals.yaml: 300 pick-up scenes x 16
# proposals, each under the scene's instruction, another object's pick-up and another verb; seeds disjoint from
# the LeRobot evaluation's), on a 2-core CPU:
#   reranker generate-dataset --config configs/dataset/default.yaml --out data/pmap_sim
#   reranker generate-proposals --config configs/dataset/base_proposals.yaml --out data/base_proposals
#   reranker build-model --config configs/scorer/shipped.yaml --runs runs/build-long
# The scorer shipped before this one, the same recipe over 8 epochs: eight_epochs.yaml; without the intent heads
# too (the one before that): ablations/no_intent.yaml; without the proposals either (the one before that):
# no_base_proposals.yaml.
# Departures from the paper's settings (configs/scorer/default.yaml), forced by a 2-core CPU: d' = 128 with
# d_ff = d' and no decoder self-attention (about a tenth of the paper's arithmetic per candidate; slim.yaml is
# d' = 256), the image encoder's input 64 x 64 through a 3-stage CNN (an 8 x 8 grid of image tokens), lr 3e-4
# with a cosine decay over 16 epochs instead of a constant 1e-5 for 50 epochs. The pieces not in the paper each
# have an overlay that takes it out (configs/scorer/ablations/, rows of reranker model-ablations): the object
# lexicon (no_lexicon.yaml), the intent heads (no_intent.yaml), the instruction's colour and category from their
# words (learned_text_colour.yaml,
# learned_text_category.yaml), the contact keyframe (grasp_keyframe.yaml), footprint targets
# (nearest_targets.yaml), the per-pixel colour head (cnn_glimpse_colour.yaml), main-path dropout
# (no_main_dropout.yaml), the colour permutation (no_colour_invariant.yaml), the attribute heads
# (no_attributes.yaml), the glimpses (no_glimpse.yaml: the paper's MTF + TCI), the width (wide.yaml: d' = 256 and
# the glimpse CNN twice as wide, 2.8x the arithmetic); previous_default.yaml is the scorer shipped before this
# one. Grounding and pipeline figures of each: benchmarks/results/grounding_options.md.
base: slim.yaml
model:
  d_model: 128
  n_heads: 4
  d_ff: 128
  glimpse:
    enabled: true
    keyframes: [contact, release, end]
    source_size: [224, 224]
    crop_frac: 0.12
    patch_px: 24
    channels: [16, 32, 64]
  attributes:
    enabled: true
    keyframe: contact  # the grasp, or the middle of a push's lowest closed stretch (glimpse.py's contact_span)
    colour_invariant: true  # colour reaches the classifier only through the attribute heads (training)
    text_colour: words  # the instruction's colour from the colour words' own token features (attributes.py)
    text_category: words  # and its category from the category nouns (attributes.category_words)
    glimpse_colour: pixels  # the glimpse's colour read pixel by pixel, pooled towards the window's centre
    glimpse_targets: footprint  # the heads learn an object from glimpses on its footprint only
    main_dropout: 0.3  # for 30% of the training samples the logits are the gate's alone
    intent: true  # the instruction's intent (task family, a push's direction) against the trajectory's (IntentHeads)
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
  options: {root: data/pmap_sim, extra_train: [data/base_proposals]}
train:
  lr: 3.0e-4
  lr_schedule: cosine
  warmup_steps: 50
  epochs: 16  # 8 in the scorer shipped before (eight_epochs.yaml)
  batch_size: 64
  seed: 0
  # Not in the paper: a pairwise ranking loss between the aligned and misaligned samples of one decision (a scene
  # and an instruction), added to the cross-entropy; without it: no_ranking_loss.yaml.
  ranking_weight: 1.0
