"""Classical Monte-Carlo localization: ROS AMCL's beam and likelihood-field models.

:class:`BeamModelPF` (kind ``beam``) and :class:`LikelihoodFieldPF` (kind
``likelihood-field``) are :class:`~pfnets.localization.model.LocalizationModel`\\ s
like PF-net: ``pfnets evaluate --model beam --sensor lidar_w`` runs them with
the paper's protocol. Their observation models run as compiled kernels
(:mod:`~pfnets.localization.classical.kernels`).
"""

from pfnets.localization.classical.models import (
    BeamConfig,
    BeamModelPF,
    ClassicalConfig,
    InteriorSampler,
    LikelihoodFieldConfig,
    LikelihoodFieldPF,
    ScanObservation,
    scan_angles,
    scan_filter_kinds,
)

__all__ = [
    "BeamModelPF",
    "BeamConfig",
    "ClassicalConfig",
    "LikelihoodFieldConfig",
    "InteriorSampler",
    "LikelihoodFieldPF",
    "ScanObservation",
    "scan_filter_kinds",
    "scan_angles",
]
