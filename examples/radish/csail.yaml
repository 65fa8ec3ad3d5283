image: csail.png
resolution: 0.05
origin: [-9.8, -41.2, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
mode: trinary
size: [1113, 1734]  # width, height in pixels (pfnets; map_server ignores it)
