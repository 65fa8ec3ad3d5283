# Stage 1 of the staged recipe, walls-only LIDAR: the fast PF-net's observation model
# trained per frame (the true pose against near and far poses) on gen4 houses, starting
# from the shipped fast-lidar-w (trained end to end on gen3 houses) with its map side
# frozen: every house's feature volume computed once.
# pfnets train --config configs/pfnet-fast-lidar-w-frames.yaml --data data/small --out runs/lidar-w-frames
kind: pfnet-frames
model:
  sensor: lidar_w
  map_mode: walls
  map_features: global
  orientation_bins: 16
  observation_width: 0.25
init_from: [fast-lidar-w]
freeze: [map_branch]
data: data/small
epochs: 1
batch_size: 32
lr: 3.0e-4
nce_near: 32
nce_far: 32
nce_sigma_xy: 0.5
nce_sigma_theta_deg: 30.0
valid_frames: 2000
