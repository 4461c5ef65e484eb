# The shipped recipe (16 epochs) on the dataset whose train split also draws its instructions from the training-only
# paraphrases (template group C: configs/dataset/more_templates.yaml; val and every test split identical to the
# default dataset's). Why: over 8 epochs the paraphrases named 88 against 83 of the 109 held-out-template
# instructions right (seed 2), and the 16 epochs lifted the held-out templates on their own; not yet measured
# together.
#   reranker build-model --config configs/scorer/more_templates_long.yaml --seeds 4 --runs runs/build-templates-long --ship outputs/candidates/templates_long_s4
base: more_templates.yaml
train:
  epochs: 16
