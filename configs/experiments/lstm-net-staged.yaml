# The LSTM network on the staged recipe's shared per-frame encoders (pfnets experiments,
# rows "LSTM network (staged encoders)"): the staged PF-net's map branch, observation
# branch (and a camera's front end), loaded by init_from and kept fixed; it trains only
# what is its own: the joint layer, the LSTM and the correction head. The experiments add
# the sensor's settings and the budget (max_minutes).
kind: lstm-net
model:
  map_mode: walls
  observation_width: 0.25
  hidden_size: 128
epochs: 4
batch_size: 8
particles: 30
bptt_steps: 4
lr: 5.0e-4
lr_decay: 0.5
lr_decay_epochs: 2
rmsprop_decay: 0.9
l2: 4.0e-6
beta: 0.36
objectives: [pose_mse]
init_sigma_xy: 0.3
init_sigma_theta_deg: 30.0
max_valid_batches: 10
