# The paper's training recipe (Sec. IV-C), for a GPU: sensor-frame scans at any heading (the
# network learns the invariance), 4096 points, the full-size network (3.05 M parameters), Adam
# lr 1e-4, 500 epochs x 512 steps x 16 scans simulated on the fly (15.5 h on a TITAN RTX).
#   mesh-mcl train --mesh FILE --out runs/NAME --config config/paper.yaml \
#       [--set train.num_workers=12]
preprocess:
  num_points: 4096
model:
  num_points: 4096
  sa_npoints: [2048, 512, 64]
  sa_nsamples: [8, 16, 16]
  num_layers: 4
heading:
  mode: 'off'
train:
  cache_size: 0
  noise_scale_max: 1.0
  dropout_max: 0.0
  clutter_variants: 0
  clutter_fraction: 0.0
  lr: 0.0001
  schedule: constant
  warmup_steps: 0
  weight_decay: 0.0
  batch_size: 16
  steps_per_epoch: 512
  epochs: 500
  confidence_warmup_steps: 512
  gate_loss: joint
