"""``pfnets.localization``: map-based localization models behind one interface.

- :mod:`~pfnets.localization.model`: :class:`LocalizationModel`, the interface
  every method implements (what it reads, how it builds its filter for a task,
  how it is saved and loaded), :class:`MapBatch` (a batch of maps),
  :class:`FilterSettings` (a task's resampling and transition noise), the
  registry of model kinds and the model files.
- :mod:`~pfnets.localization.pfnet`: PF-net, kind ``pfnet`` (transition and
  observation models, config and builder); its fast variant's observation model
  is :mod:`~pfnets.localization.pfnet_fast`, the tensor code of both
  :mod:`~pfnets.localization.pfnet_core`.
- :mod:`~pfnets.localization.odometry`: Odometry-NF, kind ``odometry-nf``.
- :mod:`~pfnets.localization.classical`: ROS AMCL's beam model (kind ``beam``)
  and likelihood field (kind ``likelihood-field``).
- :mod:`~pfnets.localization.floorplan_depth`: the floor-plan-depth localizer (kind
  ``floorplan-depth``): a camera image network predicting the walls' distances
  along rays, scored against rays cast in the map (F3Loc / UnLoc).
- :mod:`~pfnets.localization.local_maps`: the spatial transformer from a global
  map to one egocentric 28 x 28 local map per particle (its convention: particle
  at the bottom middle, facing up, row 0 furthest ahead, column 0 leftmost).
- :mod:`~pfnets.localization.observations`: sensor readings as 56 x 56 images.
- :mod:`~pfnets.localization.layers`: the network's layers in TF1 semantics.

Typical use, one batch of houses::

    model = build_pfnet(PFNetConfig(sensor="rgb", map_mode="walls"))
    pf = model.particle_filter(MapBatch.from_batch(batch), FilterSettings())
    out = pf.run(Belief(states0), shifted_controls(batch["odometry"]), model.observations(batch))
"""

from pfnets.localization.classical import BeamModelPF, ClassicalConfig, LikelihoodFieldPF
from pfnets.localization.floorplan_depth import FloorplanDepthConfig, FloorplanDepthPF, RayNet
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
from pfnets.localization.model import (
    FilterSettings,
    LocalizationModel,
    MapBatch,
    load_model,
    model_class,
    model_kinds,
    register_model,
    save_model,
    shifted_controls,
)
from pfnets.localization.observations import (
    IMAGE_SIZE,
    SENSORS,
    encode_observation,
    lidar_image,
    sensor_channels,
)
from pfnets.localization.odometry import OdometryNF, OdometryNFConfig
from pfnets.localization.pfnet import (
    MAP_MODES,
    BoundObservation,
    PFNet,
    PFNetConfig,
    PFNetObservation,
    PFNetTransition,
    SeededTransition,
    build_pfnet,
    map_mode_channels,
)
from pfnets.localization.pfnet_fast import BoundFastObservation, FastPFNet, FastPFNetObservation

__all__ = [
    "FilterSettings",
    "LocalizationModel",
    "MapBatch",
    "load_model",
    "model_class",
    "model_kinds",
    "register_model",
    "save_model",
    "shifted_controls",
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
    "SeededTransition",
    "build_pfnet",
    "map_mode_channels",
    "FastPFNet",
    "FastPFNetObservation",
    "BoundFastObservation",
    "OdometryNF",
    "OdometryNFConfig",
    "BeamModelPF",
    "ClassicalConfig",
    "LikelihoodFieldPF",
    "FloorplanDepthConfig",
    "FloorplanDepthPF",
    "RayNet",
]
