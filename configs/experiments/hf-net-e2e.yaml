# The HF network as the paper trained it (pfnets experiments, rows "HF network (end to
# end)"): every layer from scratch, end to end through the histogram filter with PF-net's
# loss (eq. 9) over 4-step BPTT segments, on the same data and within the same minutes as
# the other learned rows. The experiments add the sensor (model.sensor) and the budget.
kind: hf-net
model:
  map_mode: walls
  orientation_bins: 16
  observation_width: 0.25
  cell: 0.4
  sigma_t: 0.1
  sigma_r: 0.0873
  prune: 1.0e-4
epochs: 4
batch_size: 8
house_group: 8
particles: 30
bptt_steps: 4
lr: 1.0e-3
lr_decay: 0.5
lr_decay_epochs: 2
rmsprop_decay: 0.9
l2: 4.0e-6
beta: 0.36
objectives: [pose_mse]
soft_resampling_alpha: null
init_sigma_xy: 0.3
init_sigma_theta_deg: 30.0
max_valid_batches: 10
