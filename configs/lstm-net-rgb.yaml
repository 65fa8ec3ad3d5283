# The paper's LSTM network baseline with an RGB camera (kind: lstm-net): the estimate
# moved by the odometry, corrected by an LSTM that reads the fast PF-net's map branch at
# the estimate and its observation branch (docs/models.md, "The LSTM network"). Trained
# end to end with the paper's loss (eq. 9) and 4-step truncated BPTT, from the shipped
# staged-rgb model's map side, front end, observation branch and joint layer
# (init_from; the front end and map side kept fixed, as the staged recipe's stage 3).
# pfnets train --config configs/lstm-net-rgb.yaml --data data/small --out runs/lstm-rgb
kind: lstm-net
model:
  sensor: rgb
  front_end: true
  map_mode: walls
  observation_width: 0.25     # the staged models' width, so that init_from fits
  hidden_size: 128
init_from: [staged-rgb]
freeze: [front_end, map_branch]
data: data/small
epochs: 4
batch_size: 8
particles: 30                 # the training belief the estimate and state start from
bptt_steps: 4
lr: 5.0e-4
lr_decay: 0.5
lr_decay_epochs: 2
rmsprop_decay: 0.9
l2: 4.0e-6
beta: 0.36
objectives: [pose_mse]        # paper eq. 9 (the LSTM scores no poses: no obs_nce)
init_sigma_xy: 0.3
init_sigma_theta_deg: 30.0
max_valid_batches: 10
