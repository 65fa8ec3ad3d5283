# Stage 1b of the staged recipe (two hours or less per shipped model), walls-only
# LIDAR: stage 1a's model (configs/pfnet-fast-lidar-w-scratch.yaml) with its map side
# frozen, so every house's feature volume is computed once; the observation branch and
# the joint layers trained on, per frame (the true pose against near and far poses).
# pfnets train --config configs/pfnet-fast-lidar-w-frames.yaml --data data/small --out runs/lidar-w-frames
kind: pfnet-frames
model:
  sensor: lidar_w
  map_mode: walls
  map_features: global
  orientation_bins: 16
  observation_width: 0.25
init_from: [runs/lidar-w-scratch/model.pt]
freeze: [map_branch]
data: data/small
epochs: 1
batch_size: 32
# 2,400 of the 3,000 batches of 32 frames: 22 minutes (1 thread).
epoch_batches: 2400
lr: 3.0e-4
nce_near: 32
nce_far: 32
nce_sigma_xy: 0.5
nce_sigma_theta_deg: 30.0
valid_frames: 2000
