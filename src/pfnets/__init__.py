"""pfnets: Particle Filter Networks (Karkus, Hsu, Lee, CoRL 2018) in PyTorch.

Layers, each knowing only the ones below it:
``pfnets.geometry`` (SE(2)), ``pfnets.filtering`` (the generic differentiable
particle filter), ``pfnets.world`` (simulated houses and sensors),
``pfnets.data`` (trajectory datasets), ``pfnets.localization`` (PF-net and its
baselines) and ``pfnets.cli`` (the ``pfnets`` command).
"""

__version__ = "0.1.0"
