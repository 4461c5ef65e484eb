# The shipped recipe trained on the default-size dataset whose train split also draws its instructions from the
# training-only paraphrases (template group C: configs/dataset/more_templates.yaml); val and the test splits are
# the default dataset's own samples. Why: the text intent head names 72% of the held-out templates' instructions
# (benchmarks/results/intent_diagnosis.md).
#   reranker generate-dataset --config configs/dataset/more_templates.yaml --out data/pmap_sim_templates
#   reranker build-model --config configs/scorer/more_templates.yaml --seeds 2 --runs runs/build-templates --ship outputs/candidates/templates_s2
base: shipped.yaml
data:
  options: {root: data/pmap_sim_templates, extra_train: [data/base_proposals]}
train:
  epochs: 8  # measured before the 16-epoch schedule was shipped (eight_epochs.yaml)
