"""When a run over a log narrows its likelihood, and when it starts afresh.

:func:`~pfnets.robot.log_localization.localize_log` asks a :class:`Relocalization`
after every scan, with the belief's position spread and the scan's log evidence
(:attr:`~pfnets.robot.localizer.Localizer.log_evidence`), and acts on its
:class:`Decision`:

- ``NARROW``: a belief that had not gathered yet (a global start) now has, its
  position spread under :data:`NARROW_SPREAD`: switch to the narrowed likelihood and
  thin the belief;
- ``RELOCALIZE``: a gathered belief's evidence stayed more than ``drop`` below its
  running average (rate :data:`EVIDENCE_RATE`) for ``scans`` scans in a row: the robot
  was kidnapped or the belief settled on a wrong place, so a global localization
  starts afresh (and, once it gathers, narrows again). The drop is in nats, or, with
  ``in_spreads`` (a model whose evidence has no fixed scale: a learned one, whose
  ``observation_scale`` stretches it), in running standard deviations of the evidence
  (rate :data:`EVIDENCE_RATE`, after :data:`WARM_UP` watched scans);
- ``KEEP``: neither.

The policy holds only this bookkeeping, no filter or model, so it can be fed evidence
sequences alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from pfnets.errors import ConfigError

__all__ = [
    "NARROW_SPREAD",
    "EVIDENCE_RATE",
    "WARM_UP",
    "Decision",
    "Relocalization",
    "check_relocalize",
]

#: metres: a global run narrows its likelihood (sigma_hit 0.3 -> 0.1) once the belief's
#: position spread sqrt(var_x + var_y) falls under this.
NARROW_SPREAD = 0.5

#: The rate of the running average of the scans' log evidence that relocalization
#: compares each scan with.
EVIDENCE_RATE = 0.02

#: Scans watched (their mean and variance taken as they come) before a drop counted in
#: standard deviations is judged.
WARM_UP = 30


class Decision(Enum):
    """What to do after a scan (see the module's docstring)."""

    KEEP = "keep"
    NARROW = "narrow"
    RELOCALIZE = "relocalize"


def check_relocalize(relocalize: tuple[float, int] | None, name: str = "relocalize") -> None:
    """Raise ConfigError (naming ``name``) unless ``relocalize`` is (drop > 0, scans >= 1,
    a whole number) or None."""
    if relocalize is not None and not (
        relocalize[0] > 0 and int(relocalize[1]) == relocalize[1] >= 1
    ):
        raise ConfigError(f"{name}: expected (drop > 0, scans >= 1) or None, got {relocalize}")


@dataclass
class Relocalization:
    """The narrowing / relocalization policy of one run over a log.

    Attributes:
        relocalize: (drop, scans): relocalize after ``scans`` scans in a row whose log
            evidence (nats) is more than ``drop`` below the running average of the
            scans before them; None: never relocalize.
        narrowing: a narrowing is due (the belief has not gathered yet). Until it is
            done the evidence is not watched: a spread-out belief's evidence says
            nothing about being lost.
        in_spreads: ``drop`` counts running standard deviations of the evidence, not nats.
    """

    relocalize: tuple[float, int] | None
    narrowing: bool = False
    in_spreads: bool = False
    #: The running average of the watched scans' log evidence (None: no scan watched
    #: since the start or the last relocalization).
    average: float | None = field(default=None, init=False)
    #: Scans in a row more than ``drop`` below ``average``.
    low: int = field(default=0, init=False)
    #: With ``in_spreads``: the running variance of the watched evidence, and how many
    #: scans it holds (until :data:`WARM_UP`, the plain mean and variance).
    variance: float = field(default=0.0, init=False)
    watched: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        check_relocalize(self.relocalize)

    def step(self, spread: float, evidence: float | None) -> Decision:
        """The decision after a scan: ``spread`` the belief's position spread
        sqrt(var_x + var_y) in metres after it, ``evidence`` its log evidence (None: no
        particle explains the scan, nothing to compare)."""
        # A narrowing leaves ``average`` None (it is reset whenever a narrowing becomes
        # due), so the scan that narrows can only start the average, never relocalize.
        decision = Decision.KEEP
        if self.narrowing and spread < NARROW_SPREAD:
            self.narrowing, decision = False, Decision.NARROW
        if self.relocalize is None or self.narrowing or evidence is None:
            return decision  # only a gathered belief is watched
        drop, scans = self.relocalize
        if self.in_spreads:
            drop = drop * self.variance**0.5 if self.watched >= WARM_UP else math.inf
        if self.average is not None and evidence < self.average - drop:
            self.low += 1
        else:
            # Low scans stay out of the average, so a lost belief does not drag it down.
            self.low = 0
            self._watch(evidence)
        if self.low < scans:
            return decision
        # Lost: a global belief afresh, which must gather (and narrow) before it is watched.
        self.narrowing, self.average, self.low = True, None, 0
        self.variance, self.watched = 0.0, 0
        return Decision.RELOCALIZE

    def _watch(self, evidence: float) -> None:
        """Take a scan's evidence into the running average (and variance)."""
        self.watched += 1
        if self.average is None:
            self.average = evidence
            return
        gap = evidence - self.average
        # The plain mean and variance over the first WARM_UP scans, then the running ones.
        rate = max(EVIDENCE_RATE, 1.0 / self.watched) if self.in_spreads else EVIDENCE_RATE
        self.average += rate * gap
        self.variance += rate * ((1 - rate) * gap * gap - self.variance)
