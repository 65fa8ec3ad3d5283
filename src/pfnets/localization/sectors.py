"""A narrow-view LIDAR model read at several headings of a wider scan.

The LIDAR PF-nets are trained in simulation on the paper's LIDAR-W, a 60-degree
view ahead; a robot's laser sees 180 or 360 degrees. :class:`SectorView` reads the
wide scan as ``S`` narrow views at heading offsets ``o_1 .. o_S`` (degrees, CCW,
0 ahead): the view at ``o_j`` is the model's own beam layout turned by ``o_j``, and
a particle (x, y, theta) is scored for it as the model scores a robot at
(x, y, theta + o_j) seeing that view. The log-likelihoods of the S views add (the
views are treated as independent, as the beams of a classical beam model are), so
the filter sees the whole scan at S times the per-particle cost.

On the shipped real logs (``staged-lidar-w``, K = 1,000, scored on the odd scans after
each log's first 30 %; ``scripts/radish_pfnet.py``): the view ahead alone tracks ACES
to 0.142 m and MIT CSAIL to 0.249 m mean error, three views to 0.077 and 0.136 m.

:func:`sector_offsets` tiles a scan's field of view with views; :func:`sector_scans`
resamples the scans into them. Shapes: S views, b the model's beams, K particles.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from pfnets.errors import ConfigError, check_count
from pfnets.geometry import scan_angles, wrap_angle
from pfnets.localization.map_features import FeatureVolume
from pfnets.localization.maps import MapBatch
from pfnets.localization.model import FilterSettings, LocalizationModel
from pfnets.localization.pfnet_fast import BoundFastObservation

__all__ = ["MAX_VIEWS", "SectorView", "sector_offsets", "sector_scans", "wrap_degrees"]


#: The most views :func:`sector_offsets` gives: three 60-degree views cost ~10 ms per scan
#: at K = 1,000 on two CPU threads; a 360-degree scan gets three views 120 degrees apart.
MAX_VIEWS = 3


def sector_offsets(
    scan_fov_deg: float, view_fov_deg: float, max_views: int = MAX_VIEWS
) -> tuple[float, ...]:
    """Heading offsets (degrees, CCW) of views of ``view_fov_deg`` over a scan of
    ``scan_fov_deg`` centred ahead: the fewest that tile it, at most ``max_views``,
    evenly spaced with the outer ones at the scan's edges (a full circle: evenly around
    it, the first ahead). ``sector_offsets(180, 60) == (60, 0, -60)``;
    ``sector_offsets(360, 60) == (0, 120, -120)``."""
    if not (0 < view_fov_deg <= 360 and 0 < scan_fov_deg <= 360):
        raise ConfigError(
            f"fields of view: expected degrees in (0, 360], got scan {scan_fov_deg}, "
            f"view {view_fov_deg}"
        )
    check_count("max_views", max_views)
    n = min(max_views, max(1, math.ceil(scan_fov_deg / view_fov_deg - 1e-9)))
    if scan_fov_deg >= 360 - 1e-9:
        return tuple(float(x) for x in wrap_degrees(np.arange(n) * 360.0 / n))
    if n == 1:
        return (0.0,)
    half = (scan_fov_deg - view_fov_deg) / 2
    # Rounded to a thousandth of a degree: the same beams, and readable in reports.
    return tuple(round(float(x), 3) + 0.0 for x in np.linspace(half, -half, n))


def wrap_degrees(x: np.ndarray) -> np.ndarray:
    """Angles in degrees wrapped into [-180, 180)."""
    return (np.asarray(x, np.float64) + 180.0) % 360.0 - 180.0


def sector_scans(
    ranges: np.ndarray,
    scan_fov_deg: float,
    offsets_deg: Sequence[float],
    beams: int,
    view_fov_deg: float,
    max_range: float,
) -> np.ndarray:
    """(N, S * b) float32: scans ``ranges`` (N, n), beam 0 leftmost over ``scan_fov_deg``
    (:func:`~pfnets.geometry.scan_angles`), read as S views of ``beams`` beams over
    ``view_fov_deg`` turned by ``offsets_deg``: each view beam takes the nearest scan
    beam, capped at ``max_range``. View j is columns ``j * b .. (j + 1) * b``. A view
    beam outside the scan's field of view (more than half a beam step past its edge)
    is a ConfigError."""
    real = scan_angles(ranges.shape[1], scan_fov_deg)
    step = math.radians(scan_fov_deg) / ranges.shape[1]
    columns = []
    for o in offsets_deg:
        want = wrap_angle(scan_angles(beams, view_fov_deg) + math.radians(o))
        gap = np.abs(wrap_angle(real[None, :] - want[:, None]))
        if gap.min(1).max() > step / 2 + 1e-6:
            raise ConfigError(
                f"sectors: the view at {o:g} degrees ({view_fov_deg:g} wide) reaches past the "
                f"scan's {scan_fov_deg:g}-degree field of view"
            )
        columns.append(gap.argmin(1))
    picked = ranges[:, np.concatenate(columns)]
    return np.ascontiguousarray(np.minimum(picked, max_range), dtype=np.float32)


class SectorView(LocalizationModel):
    """``model`` (reading one sensor, ``sensor``) scored on S views of a wider scan at
    heading offsets ``offsets_deg`` (see the module): its readings are (S * b,) per step
    (:func:`sector_scans`), view j in columns ``j * b .. (j + 1) * b``; the
    log-likelihood is the sum over the views. The transition is the model's own.
    Not a model file kind: the wrapped model is the one saved."""

    kind = "sector-view"

    def __init__(self, model: LocalizationModel, offsets_deg: Sequence[float]) -> None:
        super().__init__()
        if len(model.sensors) != 1 or not len(offsets_deg):
            raise ConfigError(
                f"sectors: expected a model of one sensor and >= 1 view, got "
                f"{list(model.sensors)} and {list(offsets_deg)}"
            )
        self.model = model
        self.config = model.config
        self.offsets_deg = tuple(float(o) for o in offsets_deg)
        self.offsets = torch.tensor([math.radians(o) for o in self.offsets_deg])

    @property
    def sensors(self) -> tuple[str, ...]:
        return self.model.sensors

    @property
    def map_channels(self) -> tuple[str, ...]:
        return self.model.map_channels

    def transition_model(
        self, settings: FilterSettings, generator: torch.Generator | None = None
    ) -> Callable[[Tensor, Tensor], Tensor]:
        return self.model.transition_model(settings, generator)

    def online_motion(
        self, settings: FilterSettings, rng: np.random.Generator
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        return self.model.online_motion(settings, rng)

    def turned(self, states: Tensor) -> Tensor:
        """(B, K, 3) -> (B, S, K, 3): each particle as the robot facing each view."""
        theta = wrap_angle(states[..., None, :, 2] + self.offsets.to(states)[:, None])
        xy = states[..., None, :, :2].expand(*states.shape[:-2], len(self.offsets), -1, -1)
        return torch.cat([xy, theta[..., None]], -1)

    def observation_model(self, maps: MapBatch) -> Callable[[Tensor, Any], Tensor]:
        """``observation(states (B, K, 3), {sensor: (B, S * b)}) -> (B, K)``: the views'
        log-likelihoods summed. A fast PF-net scores all views of the batch in one call
        (its feature volume shared), any other model view by view."""
        inner = self.model.observation_model(maps)
        key, s = self.sensors[0], len(self.offsets)
        # The views' volume (each element's row repeated S times), made once per volume:
        # a new FeatureVolume per call would redo the CPU kernel's channels-last copy
        # (~36 ms for the ACES map).
        made: dict[int, tuple[FeatureVolume, FeatureVolume]] = {}

        def views_volume(v: FeatureVolume, b: int) -> FeatureVolume:
            if b not in made or made[b][0] is not v:
                rows = v.index if v.index is not None else torch.arange(b, device=v.volume.device)
                made[b] = (
                    v,
                    v.reindexed(rows.repeat_interleave(s)),
                )
            return made[b][1]

        def observation(states: Tensor, reading: Any) -> Tensor:
            scans = reading[key] if isinstance(reading, dict) else reading
            b, k = states.shape[:2]
            views = scans.reshape(b, s, -1)
            turned = self.turned(states)  # (B, S, K, 3)
            if isinstance(inner, BoundFastObservation):
                shared = views_volume(inner.volume(), b)
                ll = inner.model(
                    turned.reshape(b * s, k, 3), {key: views.reshape(b * s, -1)}, shared
                )
                return ll.view(b, s, k).sum(1)
            return torch.stack([inner(turned[:, j], {key: views[:, j]}) for j in range(s)]).sum(0)

        return observation
