# The paper's histogram-filter (HF) network baseline with an RGB camera: the belief a
# histogram over 40 cm x 40 cm cells and 16 headings, trained end to end with PF-net's
# loss (eq. 9) over 4-step BPTT segments (docs/models.md). Its observation model is the
# fast PF-net's network, started from the shipped staged-rgb model's per-frame encoders:
# the camera front end kept fixed (as every front end must be), the map branch too, so
# that each batch's feature volume is computed once, without a backward pass.
# pfnets train --config configs/hf-net-rgb.yaml --data data/small --out runs/hf-rgb
kind: hf-net
model:
  sensor: rgb
  map_mode: walls
  front_end: true
  orientation_bins: 16
  observation_width: 0.25
  observation_scale: 0.2       # staged-rgb's tuned factor: where training starts
  cell: 0.4
  sigma_t: 0.1                 # the motion update's blur: 10 cm ...
  sigma_r: 0.0873              # ... and 5 degrees
  prune: 1.0e-9                # empty the cells below 1e-9 of the mass: ~10x fewer to score
init_from: [staged-rgb]
freeze: [front_end, map_branch]
data: data/small
epochs: 1
batch_size: 8
house_group: 8                 # one house per batch: its feature volume once per batch
particles: 30                  # the tracking belief's particles, histogrammed into the grid
bptt_steps: 4
lr: 1.0e-4
lr_decay: 0.5
lr_decay_epochs: 4
rmsprop_decay: 0.9
l2: 4.0e-6
beta: 0.36
objectives: [pose_mse]
soft_resampling_alpha: null    # a histogram is never resampled
init_sigma_xy: 0.3
init_sigma_theta_deg: 30.0
max_valid_batches: 10
