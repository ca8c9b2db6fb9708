# Training configuration of the shipped demo model (mesh_mcl_ros/assets/apartment.pt): the CPU
# recipe of issue 9 (heading-canonical network, cached scans, cosine schedule), about an hour
# on 2 CPU cores. Reproduce:
#   mesh-mcl train --mesh apartment --out runs/apartment --config config/train_apartment.yaml
# For the paper's recipe (sensor-frame scans, 4096 points, full-size network, lr 1e-4,
# 500 x 512 steps on a GPU) use --config config/paper.yaml instead.
preprocess:
  num_points: 2048
model:
  head: decoder
  confidence: true
  num_points: 2048
  sa_npoints: [512, 128, 32]
  sa_nsamples: [16, 16, 16]
  num_layers: 2
heading:
  mode: walls
train:
  seed: 0
  cache_size: 30000
  noise_scale_max: 2.5
  dropout_max: 0.2
  clutter_variants: 8
  clutter_fraction: 0.6
  layout_edits: true
  lr: 0.001
  schedule: cosine
  warmup_steps: 200
  weight_decay: 0.01
  batch_size: 16
  steps_per_epoch: 500
  epochs: 20
  val_size: 256
  confidence_warmup_steps: 500
