# The first development dataset (1,600 training samples, no hindsight relabelling; superseded by dev_hindsight.yaml).
# It took about half an hour on a 2-core CPU. The paper-size dataset is configs/dataset/default.yaml.
# reranker generate-dataset --config configs/dataset/dev.yaml --out data/pmap_sim_dev
sizes: {train: 1600, val: 200, test: 200, test_unseen_templates: 100, test_unseen_objects: 100}
positive_fraction: 0.5
base_seed: 0
candidates_per_scene: 4
seen_template_groups: [A]
heldout_template_groups: [B]
heldout_objects: [7up can, blue block]
# sampler: the candidate families' default rates (policies/vla_sampler.py: DEFAULT_RATES)
repo_id_prefix: local/pmap-sim-dev
backend: local
workers: 2
batch_scenes: 16
