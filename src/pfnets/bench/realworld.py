"""Timings on the real laser logs shipped in the repository (``examples/radish``).

- ``localizer_ms_per_update``: one :meth:`~pfnets.robot.localizer.Localizer.update` (motion,
  scan, belief summary, resampling when due) keyed by model and K (1,000 and
  10,000), median over the log's scans, tracking from the first scan's pose;
- ``localize_ms_per_scan``: what ``pfnets localize`` reports (mean per scan) for each
  log with its defaults (tracking, K = 2,000, 60 beams), with its accuracy beside;
- ``learned_ms_per_update``: one update of the learned filter (``staged-lidar-w``,
  K = 1,000) reading the view ahead only, two views (45, -45 degrees) and the three
  views ``pfnets localize`` reads by default
  (:class:`~pfnets.localization.sectors.SectorView`), median over the scans after the
  first (which builds the map's feature volume), on every shipped log;
  ``threads`` the torch and numba threads it ran on.

The maps are built from the logs' even scans as ``pfnets map build`` does. Reported,
never asserted.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["bench_realworld", "EXAMPLES"]

#: The repository's example logs and maps (a checkout's, not an installed wheel's).
EXAMPLES = Path(__file__).resolve().parents[3] / "examples" / "radish"


def bench_realworld(ks: tuple[int, ...] = (1000, 10000), scans: int = 200) -> dict[str, Any]:
    """The figures above, on the ACES and MIT CSAIL logs (``scans`` updates per K)."""
    from pfnets.errors import PfnetsError
    from pfnets.io import read_carmen
    from pfnets.robot.localizer import Localizer
    from pfnets.robot.log_localization import LocalizeConfig, localize_log, localize_model
    from pfnets.robot.log_mapping import build_map

    names = ("aces", "csail")
    if not all((EXAMPLES / f"{n}-corrected.log.gz").is_file() for n in names):
        raise PfnetsError(f"{EXAMPLES}: the Radish example logs are missing (run from a checkout)")
    out: dict[str, Any] = {"localizer_ms_per_update": {}, "localize": {}}
    for name in names:
        log = read_carmen(EXAMPLES / f"{name}-corrected.log.gz")
        grid = build_map(log)
        motions = log.motions()
        for kind in ("likelihood-field", "beam"):
            setup = localize_model(LocalizeConfig(model=kind), log, grid)
            per_k = out["localizer_ms_per_update"].setdefault(kind, {}).setdefault(name, {})
            for k in ks:
                loc = Localizer(setup.model, setup.grid, particles=k)
                loc.initialize(log.scans[0].pose, (0.1, 0.1, 0.05))
                times = [
                    loc.update(motions[t] if t else None, setup.ranges[t]).seconds
                    for t in range(min(scans, len(setup.ranges)))
                ]
                per_k[str(k)] = round(float(np.median(times[1:]) * 1e3), 3)
            m = localize_log(log, grid, LocalizeConfig(model=kind), progress=False).metrics
            out["localize"].setdefault(kind, {})[name] = {
                key: (round(m[key], 4) if isinstance(m[key], float) else m[key])
                for key in ("ms_per_scan", "mean_error_m", "p95_error_m", "converged_at_scan")
            }
    out["learned_ms_per_update"] = _learned(scans)
    out["threads"] = _threads()
    out["localize_ms_per_scan"] = {
        kind: {n: v["ms_per_scan"] for n, v in logs.items()}
        for kind, logs in out["localize"].items()
    }
    return out


def _threads() -> dict[str, int]:
    import numba
    import torch

    return {"torch": torch.get_num_threads(), "numba": numba.get_num_threads()}


def _learned(scans: int) -> dict[str, dict[str, float]]:
    """{views: {log: median ms per update}} of ``staged-lidar-w`` at K = 1,000."""
    from pfnets.io import read_carmen, read_ros_map
    from pfnets.robot.localizer import Localizer
    from pfnets.robot.log_localization import LocalizeConfig, localize_model

    out: dict[str, dict[str, float]] = {}
    for name in ("aces", "csail", "freiburg-079"):
        log = read_carmen(EXAMPLES / f"{name}-corrected.log.gz")
        grid = read_ros_map(EXAMPLES / f"{name}.yaml")
        motions = log.motions()
        for views, sectors in (("ahead", (0.0,)), ("two views", (45.0, -45.0)), ("views", None)):
            config = LocalizeConfig(model="staged-lidar-w", sectors=sectors)
            setup = localize_model(config, log, grid)
            loc = Localizer(
                setup.model, setup.grid, particles=1000, transition_noise=setup.transition_noise
            )
            loc.initialize(log.scans[0].pose, (0.1, 0.1, 0.05))
            sensor = setup.model.sensors[0]
            times = [
                loc.update(motions[t] if t else None, {sensor: setup.ranges[t]}).seconds
                for t in range(min(scans, len(setup.ranges)))
            ]
            out.setdefault(views, {})[name] = round(float(np.median(times[1:]) * 1e3), 3)
    return out
