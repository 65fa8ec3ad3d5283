# The LSTM network as the paper trained it (pfnets experiments, rows "LSTM network (end to
# end)"): every layer from scratch, end to end with the paper's loss (eq. 9) over 4-step
# BPTT segments, within the same minutes as the other learned rows.
kind: lstm-net
model:
  map_mode: walls
  observation_width: 0.25
  hidden_size: 128
epochs: 4
batch_size: 8
particles: 30
bptt_steps: 4
lr: 1.0e-3
lr_decay: 0.5
lr_decay_epochs: 2
rmsprop_decay: 0.9
l2: 4.0e-6
beta: 0.36
objectives: [pose_mse]
init_sigma_xy: 0.3
init_sigma_theta_deg: 30.0
max_valid_batches: 10
