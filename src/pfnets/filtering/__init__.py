"""``pfnets.filtering``: a generic differentiable particle filter in PyTorch.

It knows nothing of robots or maps: give it a transition model
``transition(states, control) -> states`` and an observation model
``observation(states, observation) -> log_likelihood`` (any callables, usually
``nn.Module`` s) and it filters batches of sequences, differentiably::

    from pfnets.filtering import Belief, ParticleFilter, resampling, losses
    belief = Belief(states, log_weights)          # (B, K, D), (B, K) or None (uniform)
    pf = ParticleFilter(transition, observation, resampler=resampling.Systematic(),
                        resample_every=1)         # or resample_ess=0.5; resampler=None: never
    belief = pf.step(belief, control, observation)
    estimates, beliefs = pf.run(belief, controls, observations, return_beliefs=True)

Modules: :mod:`~pfnets.filtering.belief` (the weighted particle set),
:mod:`~pfnets.filtering.resampling` (resamplers and the resampling schedule),
:mod:`~pfnets.filtering.filter` (model protocols and the filter),
:mod:`~pfnets.filtering.losses` (eq. 9 and the mixture NLL),
:mod:`~pfnets.filtering.recovery` (random-particle injection, KLD-sampling),
:mod:`~pfnets.filtering.numpy_belief` (the belief's normalization, summary and systematic
resampling for one robot on NumPy arrays, compiled; imported on its own, as it needs
numba). The SE(2) helpers
of :mod:`pfnets.geometry` are re-exported. Shapes: B batch, K particles,
T time, D state.

Equation numbers are those of the paper (Karkus, Hsu and Lee, CoRL 2018, as
numbered in its LaTeX source): (1) the particle belief, (2) the transition,
(3) the observation likelihood, (4) the weight update, (5)-(6) resampling,
(7)-(8) soft-resampling, (9) the loss.
"""

from pfnets.filtering import losses, recovery, resampling
from pfnets.filtering.belief import Belief, DegenerateBeliefError, OnDegenerate
from pfnets.filtering.filter import (
    ObservationModel,
    ParticleFilter,
    RunOutput,
    Segment,
    StepRecord,
    TransitionModel,
)
from pfnets.filtering.recovery import Injection, KLDSampling, LikelihoodMonitor
from pfnets.filtering.resampling import (
    HardResampler,
    Multinomial,
    Resampler,
    Residual,
    Schedule,
    Soft,
    StopGradient,
    Stratified,
    Systematic,
)
from pfnets.geometry import compose, relative, robot_to_world, world_to_robot, wrap_angle

__all__ = [
    "Belief",
    "DegenerateBeliefError",
    "OnDegenerate",
    "ParticleFilter",
    "TransitionModel",
    "ObservationModel",
    "RunOutput",
    "Segment",
    "StepRecord",
    "Resampler",
    "HardResampler",
    "Multinomial",
    "Systematic",
    "Stratified",
    "Residual",
    "Soft",
    "StopGradient",
    "Schedule",
    "Injection",
    "KLDSampling",
    "LikelihoodMonitor",
    "recovery",
    "resampling",
    "losses",
    "wrap_angle",
    "compose",
    "relative",
    "robot_to_world",
    "world_to_robot",
]
