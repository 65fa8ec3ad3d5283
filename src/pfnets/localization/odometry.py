"""Odometry-NF: the belief moved by odometry alone, the paper's calibration baseline.

No sensor is read and every particle keeps its weight, so the estimate is the
initial belief carried along the odometry by the paper's motion model (with the
task's transition noise). It runs beside every method in every evaluation, on
the same trajectories and from the same initial particles.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import torch
from torch import Tensor

from pfnets.filtering import ParticleFilter
from pfnets.localization.maps import MapBatch
from pfnets.localization.model import FilterSettings, LocalizationModel, register_model

__all__ = ["OdometryNFConfig", "OdometryNF"]


@dataclass(frozen=True)
class OdometryNFConfig:
    """Odometry-NF has no settings of its own: its noise is the task's."""


def _no_observation(states: Tensor, observation: Any) -> Tensor:
    return states.new_zeros(states.shape[:2])


@register_model
class OdometryNF(LocalizationModel):
    """The localization model of kind ``odometry-nf``: odometry only, no filter update."""

    kind = "odometry-nf"
    kind_version = 1
    config_class = OdometryNFConfig
    learned = False

    def __init__(self, config: OdometryNFConfig | None = None) -> None:
        super().__init__()
        self.config = config or OdometryNFConfig()

    @property
    def sensors(self) -> tuple[str, ...]:
        """None: Odometry-NF reads no sensor."""
        return ()

    def observation_model(self, maps: MapBatch) -> Any:
        """A log-likelihood of 0 for every particle: the weights never change."""
        return _no_observation

    def particle_filter(
        self,
        maps: MapBatch,
        settings: FilterSettings = FilterSettings(),  # noqa: B008 (immutable)
        generator: torch.Generator | None = None,
    ) -> ParticleFilter:
        """The filter without resampling: with uniform weights it would only duplicate
        particles (and spend random draws)."""
        still = replace(settings, resampler=None, resample_every=None)
        return super().particle_filter(maps, still, generator)
