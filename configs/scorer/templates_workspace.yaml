# The two options measured on 2026-12-25 together: the training-only paraphrases (template group C,
# configs/scorer/more_templates.yaml: held-out templates 79.6 -> 82.4% at seed 2) and the workspace channels
# (configs/scorer/workspace.yaml: test / templates / objects 84.8 / 79.9 / 84.0 -> 86.1 / 82.5 / 85.3% over
# three seeds). Neither shipped alone; this measures whether their gains add.
#   reranker build-model --config configs/scorer/templates_workspace.yaml --seeds 2 --runs runs/build-templates-workspace --ship outputs/candidates/templates_workspace_s2
base: more_templates.yaml
model:
  mtf:
    workspace: {enabled: true}
