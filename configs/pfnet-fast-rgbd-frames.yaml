# Stage 2 of the staged recipe, RGB-D camera (the paper's sensor fusion column): the
# fast PF-net reads the walls-only scan its front end (a floor-plan-depth network on
# both images, configs/floorplan-depth-rgbd.yaml, trained per frame against LIDAR-W)
# predicts from the RGB-D frame; map side and starting observation model from the
# LIDAR-W stage (configs/pfnet-fast-lidar-w-frames.yaml), front end and map side
# frozen; the observation model trained per frame on the predicted scans.
# pfnets train --config configs/pfnet-fast-rgbd-frames.yaml --data data/small --out runs/rgbd-frames
kind: pfnet-frames
model:
  sensor: rgbd
  front_end: true
  map_mode: walls
  map_features: global
  orientation_bins: 16
  observation_width: 0.25
init_from: [runs/lidar-w-frames/model.pt, runs/fpd-rgbd/model.pt]
freeze: [front_end, map_branch]
data: data/small
epochs: 1
batch_size: 64
lr: 3.0e-4
nce_near: 32
nce_far: 32
nce_sigma_xy: 0.5
nce_sigma_theta_deg: 30.0
valid_frames: 2000
# Half the training houses (48,000 frames): the front end runs on every frame, and
# the stage fits the session beside the others.
max_houses: 100
