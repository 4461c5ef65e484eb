# A few samples, for tests and smoke runs: reranker generate-dataset --config configs/dataset/tiny.yaml --out /tmp/pmap_tiny
sizes: {train: 6, val: 2, test: 2}
positive_fraction: 0.5
base_seed: 0
candidates_per_scene: 2
backend: serial
workers: 1
batch_scenes: 4
