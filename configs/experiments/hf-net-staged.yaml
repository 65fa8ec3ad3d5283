# The HF network on the staged recipe's shared per-frame encoders (pfnets experiments,
# rows "HF network (staged encoders)"): its observation model is the shipped staged PF-net's
# network, loaded by init_from, with the map branch, the observation branch (and a camera's
# front end) kept fixed; it trains only what is its own: the joint layer and the head that
# score a cell. The experiments add the sensor's settings (model.sensor, model.front_end,
# model.observation_scale, init_from, freeze) and the budget (max_minutes).
kind: hf-net
model:
  map_mode: walls
  orientation_bins: 16
  observation_width: 0.25
  cell: 0.4
  sigma_t: 0.1                 # the motion update's blur: 10 cm ...
  sigma_r: 0.0873              # ... and 5 degrees
  prune: 1.0e-4                # empty the cells below 1e-4 of the mass (docs/models.md)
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
