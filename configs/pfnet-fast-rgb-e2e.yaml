# Stage 3 of the staged recipe, RGB camera (optional): the stage-2 model
# (configs/pfnet-fast-rgb-frames.yaml) trained end to end with the paper's loss and
# obs_nce through the filter, front end and map side still frozen, its likelihood
# tempered as at test time (observation_scale 0.2, the value tuned for the two-hour
# recipe's stage 2; the earlier recipe's row (e) used 0.1); the
# checkpoint chosen by one-room success on 20 valid trajectories of 100 steps.
# pfnets train --config configs/pfnet-fast-rgb-e2e.yaml --data data/small --out runs/rgb-e2e
model:
  sensor: rgb
  front_end: true
  observation_scale: 0.2
  map_mode: walls
  map_features: global
  orientation_bins: 16
  observation_width: 0.25
init_from: [runs/rgb-frames/model.pt]
freeze: [front_end, map_branch]
data: data/small
epochs: 1
max_batches: 60
batch_size: 8
house_group: 8
particles: 30
bptt_steps: 24
lr: 1.0e-4
rmsprop_decay: 0.9
l2: 4.0e-6
beta: 0.36
objectives: [pose_mse, obs_nce]
max_valid_batches: 10
select_trajectories: 20
select_every: 20
select_data: data/valid100
