image: aces.png
resolution: 0.05
origin: [-27.3, -48.35, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
mode: trinary
size: [1176, 1173]  # width, height in pixels (pfnets; map_server ignores it)
