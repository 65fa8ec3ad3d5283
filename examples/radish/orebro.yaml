image: orebro.png
resolution: 0.05
origin: [-36.7, -18.95, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
mode: trinary
size: [1501, 1318]  # width, height in pixels (pfnets; map_server ignores it)
