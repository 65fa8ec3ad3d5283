# PF-net with a depth camera and a walls-only map: the paper's training recipe.
# pfnets train --config configs/pfnet-depth.yaml --data data/small --out runs/depth
model:
  sensor: depth
  map_mode: walls
data: data/small
epochs: 12
batch_size: 24
particles: 30
bptt_steps: 4
lr: 1.0e-4
lr_decay: 0.5
lr_decay_epochs: 4
rmsprop_decay: 0.9
l2: 4.0e-6
beta: 0.36
objectives: [pose_mse]        # paper eq. 9; e.g. [pose_mse, "mixture_nll:0.1"]
soft_resampling_alpha: null   # no resampling in training
init_sigma_xy: 0.3
init_sigma_theta_deg: 30.0
