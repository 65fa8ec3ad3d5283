image: freiburg-079.png
resolution: 0.05
origin: [-25.6, -9.25, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
mode: trinary
size: [934, 368]  # width, height in pixels (pfnets; map_server ignores it)
