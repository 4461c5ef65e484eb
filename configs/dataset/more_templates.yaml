# SP-RT-1-Traj's size (11,915 / 1,000 / 1,000) plus two generalisation splits, balanced 1:1. The training
# split is hindsight-relabelled (every executed candidate is also labelled against the other instructions
# its scene hosts; up to 3 achieved + 2 missed kept: pairs that differ only in the instruction) and has
# image twins (the scene re-made with two objects of one category traded places, every candidate executed
# there too: pairs that differ only in the image); 60% of all scenes hold two objects of one category.
# Evaluation splits hold the scene's own instruction only (the deployment distribution), in scenes drawn
# the same way.
# This config: the default one with the training-only paraphrases (template group C, envs/tabletop/tasks.py) in
# the train split beside group A; val and every test split keep their templates, so they hold the same samples as
# default.yaml's; train's scenes and candidates are drawn the same way, its instructions from more templates.
# Why: the shipped scorer's text intent head names 99.6% of the seen templates' instructions and 72% of the
# held-out ones (benchmarks/results/intent_diagnosis.md); three or four templates per task family are few.
# reranker generate-dataset --config configs/dataset/more_templates.yaml --out data/pmap_sim_templates
sizes: {train: 11915, val: 1000, test: 1000, test_unseen_templates: 500, test_unseen_objects: 500}
positive_fraction: 0.5
base_seed: 0
candidates_per_scene: 4
seen_template_groups: [A]
train_template_groups: [A, C]
heldout_template_groups: [B]
heldout_objects: [7up can, blue block]
hindsight_splits: [train]
hindsight_positives: 3
hindsight_negatives: 2
twin_splits: [train]
same_category_share: 0.6
# sampler: the candidate families' default rates (policies/vla_sampler.py: DEFAULT_RATES)
repo_id_prefix: local/pmap-sim
backend: local
workers: 2
batch_scenes: 64
