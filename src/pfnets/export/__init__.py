"""Export a trained PF-net's observation model to TorchScript or ONNX, for a robot without pfnets.

What a robot's filter needs is PF-net's observation model, the log-likelihood
``log f(o | s; M)`` of one observation image o for each of K particle poses s on
a map M. Both variants export one interface (``docs/export.md``)::

    features, frame = m.map_features(map, map_size, map_resolution, map_origin)  # once per map
    log_lik = m.log_likelihood(features, frame, states, observation)              # every step

``features``: the prepared map (B, C, H, W) (faithful) or the feature volume
(B, 8, bins + 1, P, P) (fast); ``frame`` (B, 3) places it in the world. The
export modules (:mod:`~pfnets.localization.pfnet_export`) compute with
:mod:`~pfnets.localization.pfnet_core`, the code the eager models run.

- ``torchscript`` (``.pt``): the whole interface, scripted (``torch.jit.load``,
  libtorch's ``torch::jit::load``); no shape of the example inputs is baked in.
- ``onnx`` (``.onnx``): the per-step ``log_likelihood`` graph, dynamic in B, K and
  the map (lattice) size. ``map_features`` has shapes that depend on input
  values (the box filter's width, the lattice side), which torch's ONNX exporter
  cannot capture: :func:`map_features` (or the TorchScript file) computes it.

Both run the torch path in float32 (``bf16`` is ignored). Shapes: B batch, K
particles, C map channels. Units: metres, radians; images in the sensor's units.
"""

from pfnets.export.files import (
    EXPORT_FORMAT,
    EXPORT_VERSION,
    FORMATS,
    METADATA_FILE,
    export_format,
    load_metadata,
)
from pfnets.export.observation import (
    EXPORT_SENSORS,
    check_export,
    eager_log_likelihood,
    example_inputs,
    example_maps,
    export_main,
    export_observation_model,
    map_features,
)

__all__ = [
    "EXPORT_FORMAT", "EXPORT_VERSION", "METADATA_FILE", "EXPORT_SENSORS", "FORMATS",
    "export_format", "export_observation_model", "load_metadata", "map_features",
    "check_export", "example_maps", "example_inputs", "eager_log_likelihood", "export_main",
]  # fmt: skip
