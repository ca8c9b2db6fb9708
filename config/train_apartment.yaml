# Training configuration of the shipped demo model (mesh_mcl_ros/assets/apartment.pt).
# Reproduce: mesh-mcl train --mesh apartment --out runs/apartment --config config/train_apartment.yaml
# Everything not named here is the documented default (mesh-mcl config dump).
model:
  head: decoder
  confidence: true
train:
  seed: 0
  # The paper trains with lr 1e-4 for 500 epochs x 512 steps on a GPU (15.5 h). On the 2 CPU
  # cores of our build machine the budget is ~45 min (~1,700 steps), so the rate is raised to
  # 5e-4 to make progress within it; epochs are 256 steps for a finer learning curve.
  lr: 0.0005
  batch_size: 16
  steps_per_epoch: 256
  epochs: 6
  val_size: 128
