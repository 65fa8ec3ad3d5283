"""Motion models: how particles move with the odometry (paper eq. 2, and ROS AMCL's).

- :class:`PFNetTransition`, the paper's odometry transition with Gaussian noise,
  reparameterized (gradients reach learned sigmas), and :class:`SeededTransition`,
  the same bound to one run's random source;
- :func:`task_transition`, "the paper's motion with the task's noise": what every
  model without a motion model of its own moves by
  (:meth:`~pfnets.localization.model.LocalizationModel.transition_model`'s default);
- :class:`AMCLOdometryMotion`, ROS AMCL's odometry model (rotate, translate,
  rotate, each with noise from the motion's own size).

Odometry u = (dx m, dy m, dtheta rad) is the motion in the robot frame at the
previous pose. Shapes: B batch, K particles; states (B, K, 3) (x m, y m, theta rad),
theta wrapped to [-pi, pi).
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pfnets.errors import ConfigError, check_shape
from pfnets.geometry import wrap_angle
from pfnets.sampling import inverse_softplus

__all__ = ["PFNetTransition", "SeededTransition", "AMCLOdometryMotion", "task_transition"]


def _drop_fixed_sigmas(state_dict: dict[str, Any], prefix: str, *_: Any) -> None:
    """Ignore ``raw_sigmas`` in checkpoints of fixed-sigma models (saved before it stopped
    being persistent): the configured sigmas win."""
    state_dict.pop(prefix + "raw_sigmas", None)


class PFNetTransition(nn.Module):
    """The paper's odometry motion model: ``transition(states (B, K, 3), control (B, 3))``.

    Noise order as the authors' code: heading noise first, then the odometry
    translation rotated by the *noisy* heading plus isotropic position noise, then
    the odometry rotation; theta wrapped to [-pi, pi). Reparameterized
    (``s + sigma * eps``), so gradients reach learned sigmas. With both sigmas 0 and
    not learned, it is the exact composition ``pfnets.geometry.compose(s, u)``.

    Args:
        sigma_t: std of the x and y noise, metres.
        sigma_r: std of the heading noise, radians.
        learn_sigmas: trainable sigmas, ``sigma = softplus(raw)``.
        generator: the random source of the noise (None: torch's global one).
    """

    def __init__(
        self,
        sigma_t: float = 0.0,
        sigma_r: float = 0.0,
        learn_sigmas: bool = False,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if sigma_t < 0 or sigma_r < 0:
            raise ConfigError(f"sigmas must be >= 0, got sigma_t={sigma_t}, sigma_r={sigma_r}")
        self.learn_sigmas = learn_sigmas
        self.generator = generator
        if learn_sigmas:
            if sigma_t <= 0 or sigma_r <= 0:
                raise ConfigError(
                    f"learn_sigmas needs sigma_t > 0 and sigma_r > 0, got {sigma_t}, {sigma_r}"
                )
            raw = [inverse_softplus(sigma_t), inverse_softplus(sigma_r)]
            self.raw_sigmas = nn.Parameter(torch.tensor(raw, dtype=torch.float32))
        else:
            # Not persistent: a checkpoint trained with sigma = 0 must not overwrite the
            # sigmas configured for evaluation (the paper localizes with 4 cm, 5 deg).
            self.register_buffer("raw_sigmas", torch.tensor([sigma_t, sigma_r]), persistent=False)
            self._register_load_state_dict_pre_hook(_drop_fixed_sigmas)

    @property
    def sigmas(self) -> Tensor:
        """(sigma_t m, sigma_r rad), shape (2,)."""
        return F.softplus(self.raw_sigmas) if self.learn_sigmas else self.raw_sigmas

    def extra_repr(self) -> str:
        sigma_t, sigma_r = self.sigmas.tolist()
        return f"sigma_t={sigma_t:.4g} m, sigma_r={sigma_r:.4g} rad, learn={self.learn_sigmas}"

    def seeded(self, generator: torch.Generator | None) -> SeededTransition:
        """This model drawing its noise from ``generator`` (this module is not changed)."""
        return SeededTransition(self, generator)

    def forward(
        self, states: Tensor, control: Tensor, generator: torch.Generator | None = None
    ) -> Tensor:
        """states (B, K, 3), control (B, 3) robot-frame odometry -> new states (B, K, 3).

        ``generator`` (default: the one given at construction) draws the noise.
        """
        check_shape("states", states, (None, None, 3), "(B, K, 3)")
        check_shape("control (odometry)", control, (states.shape[0], 3), "(B, 3)")
        control = control.to(states.dtype)[:, None, :]  # (B, 1, 3)
        x, y, theta = states.unbind(-1)
        dx, dy, dtheta = control.unbind(-1)
        noisy = self.learn_sigmas or bool((self.raw_sigmas != 0).any())
        if noisy:
            sigma_t, sigma_r = self.sigmas.to(states.device, states.dtype).unbind()
            eps = torch.randn(
                states.shape,
                generator=generator if generator is not None else self.generator,
                dtype=states.dtype,
                device=states.device,
            )
            theta = theta + sigma_r * eps[..., 2]
        cos, sin = torch.cos(theta), torch.sin(theta)
        x = x + dx * cos - dy * sin
        y = y + dx * sin + dy * cos
        if noisy:
            x = x + sigma_t * eps[..., 0]
            y = y + sigma_t * eps[..., 1]
        return torch.stack([x, y, wrap_angle(theta + dtheta)], -1)


class SeededTransition(nn.Module):
    """A :class:`PFNetTransition` bound to a generator: ``(states, control) -> states``.

    What a filter gets, so that a run's noise comes from its own generator without
    setting (and forgetting to restore) an attribute of the shared model. The
    transition is a submodule: its learned sigmas are this module's parameters.
    """

    def __init__(self, transition: PFNetTransition, generator: torch.Generator | None) -> None:
        super().__init__()
        self.transition = transition
        self.generator = generator

    def forward(self, states: Tensor, control: Tensor) -> Tensor:
        """states (B, K, 3), control (B, 3) -> new states (B, K, 3)."""
        return self.transition(states, control, generator=self.generator)


class AMCLOdometryMotion(nn.Module):
    """AMCL's odometry motion model: ``transition(states (B, K, 3), control (B, 3))``.

    The odometry (dx, dy, dtheta) in the robot frame is decomposed into a rotation
    rot1 towards the motion, a translation and a final rotation rot2, each
    perturbed by Gaussian noise with variance ``alpha1 rot^2 + alpha2 trans^2``
    (rotations) and ``alpha3 trans^2 + alpha4 (rot1^2 + rot2^2)`` (translation);
    for a backward motion the rotations' noise uses the angle to the reverse
    direction, as AMCL does.
    """

    def __init__(
        self, alphas: tuple[float, float, float, float], generator: torch.Generator | None = None
    ) -> None:
        super().__init__()
        self.alphas = alphas
        self.generator = generator

    def forward(self, states: Tensor, control: Tensor) -> Tensor:
        """states (B, K, 3), control (B, 3) -> (B, K, 3)."""
        check_shape("control (odometry)", control, (states.shape[0], 3), "(B, 3)")
        a1, a2, a3, a4 = self.alphas
        dx, dy, dtheta = control.to(states.dtype)[:, None, :].unbind(-1)  # (B, 1) each
        trans = torch.hypot(dx, dy)
        rot1 = torch.where(trans < 0.01, torch.zeros_like(trans), torch.atan2(dy, dx))
        rot2 = wrap_angle(dtheta - rot1)
        # The angle to the nearer of forward and backward, so reversing is not a big turn.
        n1 = torch.minimum(wrap_angle(rot1).abs(), wrap_angle(rot1 - math.pi).abs())
        n2 = torch.minimum(wrap_angle(rot2).abs(), wrap_angle(rot2 - math.pi).abs())
        eps = torch.randn(
            states.shape, generator=self.generator, dtype=states.dtype, device=states.device
        )
        # Noise scales from the measured motion (AMCL's delta_rot1, delta_trans, delta_rot2).
        s_rot1 = (a1 * n1**2 + a2 * trans**2).sqrt()
        s_trans = (a3 * trans**2 + a4 * (n1**2 + n2**2)).sqrt()
        s_rot2 = (a1 * n2**2 + a2 * trans**2).sqrt()
        rot1 = rot1 + s_rot1 * eps[..., 0]
        trans = trans + s_trans * eps[..., 1]
        rot2 = rot2 + s_rot2 * eps[..., 2]
        x, y, theta = states.unbind(-1)
        heading = theta + rot1
        x = x + trans * torch.cos(heading)
        y = y + trans * torch.sin(heading)
        return torch.stack([x, y, wrap_angle(heading + rot2)], -1)


def task_transition(
    noise: tuple[float, float] | None, generator: torch.Generator | None = None
) -> SeededTransition:
    """The paper's motion with a task's noise (sigma_t m, sigma_r rad; None: none),
    drawing from ``generator``: how a model without a motion model of its own moves."""
    sigma_t, sigma_r = noise or (0.0, 0.0)
    return PFNetTransition(sigma_t, sigma_r).seeded(generator)
