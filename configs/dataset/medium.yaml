# A few hundred samples: the throughput / balance / family benchmark (benchmarks/bench_dataset.py).
sizes: {train: 120, val: 15, test: 15, test_unseen_templates: 15, test_unseen_objects: 15}
positive_fraction: 0.5
base_seed: 0
candidates_per_scene: 4
hindsight_splits: [train]  # as configs/dataset/default.yaml
hindsight_positives: 3
hindsight_negatives: 2
backend: local
workers: 2
batch_scenes: 16
