# Stage 1a of the staged recipe (two hours or less per shipped model), walls-only
# LIDAR, from scratch: the fast PF-net's whole observation model (map branch included)
# trained per frame on gen4 houses, the true pose against near and far poses. The map
# side is trainable, so every batch recomputes its house's feature volume (and its
# gradient). Stage 1b (pfnet-fast-lidar-w-frames.yaml) then freezes the map side and
# trains the rest on cached volumes.
# pfnets train --config configs/pfnet-fast-lidar-w-scratch.yaml --data data/small --out runs/lidar-w-scratch
kind: pfnet-frames
model:
  sensor: lidar_w
  map_mode: walls
  map_features: global
  orientation_bins: 16
  observation_width: 0.25
data: data/small
epochs: 1
batch_size: 32
# 480 of the 3,000 batches of 32 frames: 18 minutes (2.1 s per batch, 1 thread), every
# batch's house volume with its gradient.
epoch_batches: 480
lr: 1.0e-3
nce_near: 32
nce_far: 32
nce_sigma_xy: 0.5
nce_sigma_theta_deg: 30.0
valid_frames: 2000
