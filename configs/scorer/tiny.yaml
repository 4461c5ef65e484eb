# A tiny model for tests and smoke runs: 32x32 images, hashed text, seconds per epoch on a CPU.
base: default.yaml
model:
  d_model: 64
  n_heads: 4
  d_ff: 128
  dropout: 0.0
  mtf:
    segment_length: 8
    s4: {n_blocks: 2, d_state: 16}
encoders:
  text: hash
  hash_dim: 32
  image_size: [32, 32]
  cnn_channels: [16, 32]
data:
  options: {n_objects: 2, T_range: [16, 32], sizes: {train: 2000, val: 300, test: 300}}
train:
  lr: 1.0e-3
  batch_size: 64
  epochs: 12
  eval_batch_size: 300
