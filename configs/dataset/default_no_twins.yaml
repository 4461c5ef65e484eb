# The default dataset before image twins and same-category scenes (the data of the scorer shipped until
# 2026-12-16, and the no-twins row of the grounding ablations). SP-RT-1-Traj's size (11,915 / 1,000 / 1,000) plus two generalisation splits, balanced 1:1. The training
# split is hindsight-relabelled (every executed candidate is also labelled against the other instructions
# its scene hosts; up to 3 achieved + 2 missed kept: see dev_hindsight.yaml); evaluation splits hold the
# scene's own instruction only.
# reranker generate-dataset --config configs/dataset/default_no_twins.yaml --out data/pmap_sim_no_twins
sizes: {train: 11915, val: 1000, test: 1000, test_unseen_templates: 500, test_unseen_objects: 500}
positive_fraction: 0.5
base_seed: 0
candidates_per_scene: 4
seen_template_groups: [A]
heldout_template_groups: [B]
heldout_objects: [7up can, blue block]
hindsight_splits: [train]
hindsight_positives: 3
hindsight_negatives: 2
# sampler: the candidate families' default rates (policies/vla_sampler.py: DEFAULT_RATES)
repo_id_prefix: local/pmap-sim
backend: local
workers: 2
batch_scenes: 64
