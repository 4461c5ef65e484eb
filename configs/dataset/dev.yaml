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
sampler:
  rates: {correct: 0.40, noisy: 0.15, wrong_object: 0.08, wrong_destination: 0.07, wrong_action: 0.07,
          grasp_miss: 0.05, release_error: 0.05, rotated_grasp: 0.04, through_table: 0.03,
          out_of_reach: 0.03, too_fast: 0.03}
repo_id_prefix: local/pmap-sim-dev
backend: local
workers: 2
batch_scenes: 16
