"""``pfnets.localization``: map-based localization models behind one interface.

This package is the door: import from ``pfnets.localization``, not from its modules
(they may move). It is built on two floors.

The shared floor, which knows no kind:

- :mod:`~pfnets.localization.model`: :class:`LocalizationModel`, the interface every
  method implements, :class:`FilterSettings` (a task's resampling and transition
  noise), the registry of kinds (:func:`register_model`), the model files
  (:func:`save_model`, :func:`load_model`) and :func:`open_model`, the one door to a
  model by name (a registered kind, a shipped name, or a path);
- :mod:`~pfnets.localization.maps`: :class:`MapBatch`, a batch of maps;
- :mod:`~pfnets.localization.motion`: the paper's odometry transition
  (:class:`PFNetTransition`), AMCL's odometry motion, :func:`task_transition`;
- :mod:`~pfnets.localization.ray_net`: :class:`RayNet`, a camera frame read as a scan;
- :mod:`~pfnets.localization.local_maps`, :mod:`~pfnets.localization.observations`,
  :mod:`~pfnets.localization.layers`, :mod:`~pfnets.localization.pfnet_core`,
  :mod:`~pfnets.localization.map_features` (the fast variant's feature volume) and
  :mod:`~pfnets.localization.fast_kernels` (its compiled kernel): the PF-net's pieces;
  and :mod:`~pfnets.localization.pfnet_base`, what both PF-net kinds share.

The kinds, one file each, which import only the shared floor and register
themselves: ``pfnet`` (:mod:`~pfnets.localization.pfnet`, the paper's network),
``pfnet-fast`` (:mod:`~pfnets.localization.pfnet_fast`), ``floorplan-depth``
(:mod:`~pfnets.localization.floorplan_depth`, F3Loc / UnLoc style), ``beam`` and
``likelihood-field`` (:mod:`~pfnets.localization.classical`, ROS AMCL's models),
``odometry-nf`` (:mod:`~pfnets.localization.odometry`), ``lstm-net``
(:mod:`~pfnets.localization.lstm_net`, the paper's LSTM network baseline), ``hf-net``
(:mod:`~pfnets.localization.hf_net`, the paper's histogram-filter baseline).
``docs/design.md`` adds a kind in 20 lines. Above the kinds, using them:
:mod:`~pfnets.localization.sectors` (a wide scan read as narrow views) and
:mod:`~pfnets.localization.pfnet_export` (the PF-nets' scriptable export modules).

Typical use, one batch of houses::

    model = open_model("staged-rgb")   # a shipped model; or a path, or a kind ("beam")
    pf = model.particle_filter(MapBatch.from_batch(batch), FilterSettings())
    out = pf.run(Belief(states0), shifted_controls(batch["odometry"]), model.observations(batch))
"""

from pfnets.localization.classical import (
    BeamConfig,
    BeamModelPF,
    ClassicalConfig,
    LikelihoodFieldConfig,
    LikelihoodFieldPF,
    scan_filter_kinds,
)
from pfnets.localization.floorplan_depth import FloorplanDepthConfig, FloorplanDepthPF
from pfnets.localization.hf_net import BoundHFObservation, HFNet, HFNetConfig, HFObservation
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
from pfnets.localization.lstm_net import LSTMBelief, LSTMNet, LSTMNetConfig, LSTMNetFilter
from pfnets.localization.maps import MapBatch
from pfnets.localization.model import (
    FilterSettings,
    LocalizationModel,
    built_kinds,
    load_model,
    model_class,
    model_kinds,
    open_model,
    register_model,
    save_model,
    shifted_controls,
)
from pfnets.localization.motion import (
    AMCLOdometryMotion,
    PFNetTransition,
    SeededTransition,
    task_transition,
)
from pfnets.localization.observations import (
    IMAGE_SIZE,
    SCAN_SENSORS,
    SENSORS,
    encode_observation,
    lidar_image,
    reads_one_scan,
    sensor_channels,
)
from pfnets.localization.odometry import OdometryNF, OdometryNFConfig
from pfnets.localization.pfnet import BoundObservation, PFNet, PFNetObservation
from pfnets.localization.pfnet_base import (
    MAP_MODES,
    PFNetBase,
    PFNetConfig,
    PFNetObservationBase,
    build_pfnet,
    map_mode_channels,
)
from pfnets.localization.pfnet_fast import BoundFastObservation, FastPFNet, FastPFNetObservation
from pfnets.localization.ray_net import RayNet, ray_nll
from pfnets.shipped import ShippedModel, shipped_models

__all__ = [
    "FilterSettings",
    "LocalizationModel",
    "MapBatch",
    "ShippedModel",
    "load_model",
    "built_kinds",
    "model_class",
    "model_kinds",
    "open_model",
    "register_model",
    "save_model",
    "shifted_controls",
    "shipped_models",
    "AMCLOdometryMotion",
    "PFNetTransition",
    "SeededTransition",
    "task_transition",
    "LOCAL_MAP_CELL",
    "LOCAL_MAP_SIZE",
    "LocalMaps",
    "PreparedMap",
    "box_filter_taps",
    "local_map_grid",
    "local_maps",
    "prepare_map",
    "IMAGE_SIZE",
    "SCAN_SENSORS",
    "SENSORS",
    "reads_one_scan",
    "encode_observation",
    "lidar_image",
    "sensor_channels",
    "MAP_MODES",
    "PFNetBase",
    "PFNetConfig",
    "PFNetObservationBase",
    "build_pfnet",
    "map_mode_channels",
    "BoundObservation",
    "PFNet",
    "PFNetObservation",
    "FastPFNet",
    "FastPFNetObservation",
    "BoundFastObservation",
    "OdometryNF",
    "OdometryNFConfig",
    "BeamConfig",
    "BeamModelPF",
    "ClassicalConfig",
    "LikelihoodFieldConfig",
    "LikelihoodFieldPF",
    "scan_filter_kinds",
    "FloorplanDepthConfig",
    "FloorplanDepthPF",
    "HFNet",
    "HFNetConfig",
    "HFObservation",
    "BoundHFObservation",
    "RayNet",
    "ray_nll",
    "LSTMBelief",
    "LSTMNet",
    "LSTMNetConfig",
    "LSTMNetFilter",
]
