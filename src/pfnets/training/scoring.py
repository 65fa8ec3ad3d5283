"""A frame's true pose scored against candidate poses: the loss of PF-net's observation
model per frame (:class:`~pfnets.training.frames.NCEObjective`) and on a real log's
frames (:mod:`~pfnets.robot.log_finetune`).

:class:`HouseScorer` scores poses of frames of one house (or one log's map), with
the map prepared once, and the fast PF-net's feature volume kept when the map
branch is frozen; :class:`Candidates` draws each frame's negatives (near poses
around the true pose, far poses uniform over the map); :func:`nce_frame_loss` is a
batch's softmax cross-entropy of the true pose
(:func:`~pfnets.training.objectives.nce_loss`). Units: metres, radians.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np
import torch
from torch import Tensor

from pfnets.data.dataset import TrajectoryDataset
from pfnets.data.frames import Frames, frame_readings
from pfnets.localization import FastPFNetObservation, MapBatch, PFNetBase
from pfnets.localization.map_features import FeatureVolume
from pfnets.training.objectives import nce_candidates, nce_loss

__all__ = ["Candidates", "HouseScorer", "dataset_maps", "nce_frame_loss"]


def dataset_maps(dataset: TrajectoryDataset, device: torch.device) -> Callable[[int], MapBatch]:
    """House h -> the map of house h of ``dataset`` as a batch of one, on ``device``."""

    def house_map(h: int) -> MapBatch:
        entry = dataset.house_map(h)
        return MapBatch(
            entry["map"][None].to(device),
            entry["map_size"][None].to(device),
            entry["map_resolution"][None].to(device),
            entry["map_origin"][None].to(device),
        )

    return house_map


class HouseScorer:
    """Scores poses of frames of one house at a time: ``scorer(h, states (M, K, 3),
    readings) -> (M, K)`` log-likelihoods, with the map of house ``h`` (``house_map(h)``,
    a batch of one on ``device``) read (and prepared) once per house.

    For the fast PF-net whose map branch has no trainable parameter the feature
    volume of each house is computed once (without gradient) and kept: ``cached``
    says so. Otherwise the volume (or the faithful model's local maps) is computed
    at every call, with the current weights.
    """

    def __init__(
        self, model: PFNetBase, house_map: Callable[[int], MapBatch], device: torch.device
    ) -> None:
        self.model, self.house_map, self.device = model, house_map, device
        obs = model.observation
        self.fast = isinstance(obs, FastPFNetObservation)
        self.cached = self.fast and not any(p.requires_grad for p in obs.map_branch.parameters())
        self._maps: dict[int, MapBatch] = {}
        self._volumes: dict[int, FeatureVolume] = {}

    def maps(self, h: int, m: int = 1) -> MapBatch:
        """House ``h``'s map as a batch of ``m`` (views of one map)."""
        if h not in self._maps:
            self._maps[h] = self.house_map(h)
        return self._maps[h].expand(m)

    def volume(self, h: int) -> FeatureVolume:
        """House ``h``'s feature volume of the current weights (cached when frozen)."""
        if self.cached and h in self._volumes:
            return self._volumes[h]
        obs = cast(FastPFNetObservation, self.model.observation)  # self.fast: the fast kind
        maps = self.maps(h)
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.cached):
            volume = obs.feature_volume(obs.prepare_map(maps), maps.size)
        if self.cached:
            self._volumes[h] = volume
        return volume

    def __call__(self, h: int, states: Tensor, readings: dict[str, Tensor]) -> Tensor:
        m = states.shape[0]
        if not self.fast:
            return self.model.observation_model(self.maps(h, m))(states, readings)
        # Every element reads the one map's row.
        shared = self.volume(h).reindexed(torch.zeros(m, dtype=torch.long, device=states.device))
        return self.model.observation(states, readings, shared)


@dataclass(frozen=True)
class Candidates:
    """The poses a frame's true pose is scored against (the NCE loss's negatives).

    Attributes:
        near: poses drawn around the true pose, N(0, diag(sigma_xy, sigma_xy,
            sigma_theta)); ``fine`` of them at a quarter of that spread.
        far: poses uniform over the map and in heading.
        sigma_xy, sigma_theta: the near poses' spread (metres, radians).
        fine: how many near poses are drawn at a quarter of the spread (where a
            filter's accuracy is decided, among poses a few centimetres apart).
    """

    near: int
    far: int
    sigma_xy: float
    sigma_theta: float
    fine: int = 0

    def draw(self, truth: Tensor, maps: MapBatch, generator: torch.Generator) -> Tensor:
        """The true poses (M, 3) followed by their candidates: (M, 1 + near + far, 3)."""
        near, g = self.near - self.fine, generator
        wide = nce_candidates(truth, maps, near, self.far, self.sigma_xy, self.sigma_theta, g)
        if not self.fine:
            return wide
        xy, theta = self.sigma_xy / 4, self.sigma_theta / 4
        close = nce_candidates(truth, maps, self.fine, 0, xy, theta, g)
        return torch.cat([wide, close[:, 1:]], 1)


def nce_frame_loss(
    scorer: HouseScorer,
    frames: Frames,
    index: np.ndarray,
    candidates: Candidates,
    generator: torch.Generator,
) -> tuple[Tensor, Tensor]:
    """The mean NCE loss of the frames ``index`` (all of one house) and their
    (M, 1 + near + far) scores, the true pose first."""
    device = scorer.device
    h = int(frames.house[index[0]])
    data = frames.subset(index)
    readings = frame_readings(data, scorer.model.sensors, device)
    truth = torch.from_numpy(data["poses"]).to(device)
    scores = scorer(h, candidates.draw(truth, scorer.maps(h, len(index)), generator), readings)
    return nce_loss(scores).mean(), scores
