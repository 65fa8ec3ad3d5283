# The staged recipe for the paper's LIDAR (made from the depth frame: furniture and
# fixtures the map does not show): the LIDAR-W stage's model
# (configs/pfnet-fast-lidar-w-frames.yaml) with its map side frozen, the observation
# branch and the joint layers trained on, per frame, on the LIDAR's scans (the true pose
# against near and far poses). The scans the map does not explain are what it learns
# to weigh down.
# pfnets train --config configs/pfnet-fast-lidar-frames.yaml --data data/small --out runs/lidar-frames
kind: pfnet-frames
model:
  sensor: lidar
  map_mode: walls
  map_features: global
  orientation_bins: 16
  observation_width: 0.25
init_from: [runs/lidar-w-frames/model.pt]
freeze: [map_branch]
data: data/small
epochs: 1
batch_size: 32
# 2,400 of the 3,000 batches of 32 frames: about 22 minutes (1 thread).
epoch_batches: 2400
lr: 3.0e-4
nce_near: 32
nce_far: 32
nce_sigma_xy: 0.5
nce_sigma_theta_deg: 30.0
valid_frames: 2000
