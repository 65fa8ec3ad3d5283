"""``pfnets.localization``: map-based localization models, PF-net first.

- :mod:`~pfnets.localization.local_maps`: the spatial transformer from a global
  map to one egocentric 28 x 28 local map per particle (its convention: particle
  at the bottom middle, facing up, row 0 furthest ahead, column 0 leftmost).
- :mod:`~pfnets.localization.observations`: sensor readings as 56 x 56 images.
- :mod:`~pfnets.localization.layers`: the network's layers in TF1 semantics.
- :mod:`~pfnets.localization.pfnet`: the transition and observation models, the
  config and the builder.
- :mod:`~pfnets.localization.speed`: benchmarks of the observation model.

Typical use, one batch of houses::

    net = build_pfnet(PFNetConfig(sensor="rgb", map_mode="walls"))
    pf = net.particle_filter(batch["map"], batch["map_size"], batch["map_resolution"],
                             batch["map_origin"], resampler=None)
    out = pf.run(Belief(states0), controls, {"rgb": batch["rgb"]})
"""

from pfnets.localization.local_maps import (
    LOCAL_MAP_CELL,
    LOCAL_MAP_SIZE,
    LocalMaps,
    PreparedMap,
    box_filter_taps,
    local_map_grid,
    local_maps,
    prepare_map,
)
from pfnets.localization.observations import (
    IMAGE_SIZE,
    SENSORS,
    encode_observation,
    lidar_image,
    sensor_channels,
)
from pfnets.localization.pfnet import (
    MAP_MODES,
    BoundObservation,
    PFNet,
    PFNetConfig,
    PFNetObservation,
    PFNetTransition,
    build_pfnet,
    map_channel_count,
)

__all__ = [
    "LOCAL_MAP_CELL",
    "LOCAL_MAP_SIZE",
    "LocalMaps",
    "PreparedMap",
    "box_filter_taps",
    "local_map_grid",
    "local_maps",
    "prepare_map",
    "IMAGE_SIZE",
    "SENSORS",
    "encode_observation",
    "lidar_image",
    "sensor_channels",
    "MAP_MODES",
    "BoundObservation",
    "PFNet",
    "PFNetConfig",
    "PFNetObservation",
    "PFNetTransition",
    "build_pfnet",
    "map_channel_count",
]
