"""pfnets: Particle Filter Networks (Karkus, Hsu, Lee, CoRL 2018) in PyTorch.

Layers, each knowing only the ones below it (``docs/design.md``):
``pfnets.geometry`` (SE(2)), ``pfnets.filtering`` (the generic differentiable
particle filter), ``pfnets.world`` (simulated houses and sensors),
``pfnets.data`` (trajectory datasets), ``pfnets.localization`` (localization
models behind one interface: PF-net, Odometry-NF), ``pfnets.training`` (the
training loop and its objectives), ``pfnets.evaluate`` (the paper's protocol)
and ``pfnets.cli`` (the ``pfnets`` command). Shared helpers:
``pfnets.errors``, ``pfnets.atomic``, ``pfnets.runtime``, ``pfnets.config``.
"""

__version__ = "0.1.0"
