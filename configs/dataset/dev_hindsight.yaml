# The development dataset with hindsight relabelling (the data behind the shipped scorer from 2026-12-12):
# every executed training candidate is also labelled, by the same success predicates on the same physics,
# against the other instructions its scene can host, and up to 3 achieved + 2 missed ones are kept. That
# puts the same image and trajectory next to instructions it does and does not accomplish, which is the
# signal that makes the scorer read the instruction and the image (without it the development scorer
# learned trajectory-only cues: shuffling images or instructions changed its accuracy by < 1 point).
# Validation and test splits hold the scene's own instruction only (the deployment distribution).
#   reranker generate-dataset --config configs/dataset/dev_hindsight.yaml --out data/pmap_sim_hs
sizes: {train: 4000, val: 300, test: 300, test_unseen_templates: 200, test_unseen_objects: 200}
positive_fraction: 0.5
base_seed: 1
candidates_per_scene: 4
seen_template_groups: [A]
heldout_template_groups: [B]
heldout_objects: [7up can, blue block]
hindsight_splits: [train]
hindsight_positives: 3
hindsight_negatives: 2
# sampler: the candidate families' default rates (policies/vla_sampler.py: DEFAULT_RATES)
repo_id_prefix: local/pmap-sim-hs
backend: local
workers: 2
batch_scenes: 16
