# The floor-plan-depth localizer (F3Loc / UnLoc's observation model) on an RGB-D camera
# (the paper's sensor fusion column):
# an image network predicting the walls' distances along 54 rays, trained per frame
# against the LIDAR-W scans every simulated frame carries (training only).
# pfnets train --config configs/floorplan-depth-rgbd.yaml --data data/small --out runs/fpd-rgbd
kind: floorplan-depth
model:
  sensor: rgbd
  density: laplace
  width: 32
data: data/small
# One epoch: 750 batches, 13 minutes with 1 torch thread.
epochs: 1
batch_size: 128
lr: 2.0e-3
weight_decay: 1.0e-4
flip: true
valid_frames: 4800
