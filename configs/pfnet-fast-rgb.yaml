# The fast PF-net (global map features, pointwise joint layer) with an RGB camera,
# trained with the per-frame discriminative loss beside the paper's.
# pfnets train --config configs/pfnet-fast-rgb.yaml --data data/small --out runs/fast-rgb
model:
  sensor: rgb
  map_mode: walls
  map_features: global
  orientation_bins: 16
  observation_width: 0.25
data: data/small
epochs: 4
batch_size: 8
house_group: 8               # one house per batch: its map features once per batch
particles: 30
bptt_steps: 24                # one segment: the map features are computed once per batch
lr: 5.0e-4
lr_decay: 0.5
lr_decay_epochs: 2
rmsprop_decay: 0.9
l2: 4.0e-6
beta: 0.36
objectives: [pose_mse, obs_nce]
nce_near: 32
nce_far: 32
nce_sigma_xy: 0.5
nce_sigma_theta_deg: 30.0
soft_resampling_alpha: null
init_sigma_xy: 0.3
init_sigma_theta_deg: 30.0
max_valid_batches: 10
