"""What a run over a log reports: a localization's summary for machines
(:func:`localize_summary`) and its lines for people (:func:`localize_lines`), and a
fine-tuning run's lines (:func:`finetune_lines`); ``pfnets localize`` and ``pfnets
finetune`` print them.

The figures are :func:`~pfnets.robot.log_localization.localize_log`'s metrics; this
module only words them.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pfnets.robot.log_localization import LocalizeConfig

__all__ = ["SUMMARY_KEYS", "localize_summary", "localize_lines", "finetune_lines"]

#: The metrics a run's one-line JSON summary holds (the full set is in its JSON file).
SUMMARY_KEYS = (
    "mean_error_m",
    "p95_error_m",
    "converged_at_scan",
    "ms_per_scan",
    "first_scan_ms",
    "scans",
    "particles",
    "skipped_lines",
    "warnings",
)


def localize_summary(metrics: Mapping[str, Any], paths: Mapping[str, Path]) -> dict[str, Any]:
    """The run's headline metrics (:data:`SUMMARY_KEYS`, None where absent), its JSON
    report's path and, where one was written, the pose bag's."""
    summary = {k: metrics.get(k) for k in SUMMARY_KEYS} | {"report": str(paths["json"])}
    return summary | ({"pose_bag": str(paths["bag"])} if "bag" in paths else {})


def localize_lines(
    metrics: Mapping[str, Any], config: LocalizeConfig, paths: Mapping[str, Path]
) -> list[str]:
    """The run in a few lines: scans, model and speed; the error over the scored scans (or
    why there is none); the odometry's check; relocalizations; skipped log lines; the
    files written."""
    m = metrics
    lines = [
        f"{m['scans']} scans, {m['model']}, {m['init']} (K = {m['particles']}): "
        f"{m['ms_per_scan']:.2f} ms per scan (the first: {m['first_scan_ms']:.0f} ms)"
    ]
    if "mean_error_m" in m:
        lines.append(
            f"error over the {config.score}-numbered scans: mean {m['mean_error_m']:.3f} m, "
            f"95th percentile {m['p95_error_m']:.3f} m; converged at scan "
            f"{m['converged_at_scan']} (error < {config.converge_radius} m to the end)"
        )
    else:
        lines.append(m["note"])
    lines.append(_odometry_line(m["odometry_check"]))
    if m["relocalized_at_scans"]:
        lines.append(f"lost and localized afresh at scans {m['relocalized_at_scans']}")
    if m["skipped_lines"]:
        lines.append(f"{m['skipped_lines']} bad lines skipped")
    lines.extend(f"warning: {w}" for w in m.get("warnings", ()))
    lines.extend(f"{kind}: {path}" for kind, path in paths.items())
    return lines


def _odometry_line(check: Mapping[str, Any]) -> str:
    """The odometry check in one line: its drift, the implausible increments (the first
    three named) and the increments without time."""
    drift = (
        f"drift {check['drift_percent']:.1f} m per 100 m (final "
        f"{check['odometry_final_error_m']:.1f} m off after {check['path_length_m']:.0f} m); "
        if check.get("drift_percent") is not None
        else ""
    )
    named = "".join(
        f"; scan {f['scan']} (line {f['line']}): {f['speed_m_s']:.2f} m/s, "
        f"{f['turn_rate_rad_s']:.2f} rad/s"
        for f in check["implausible"][:3]
    )
    untimed = (
        f"; {check['untimed_increments']} not timed (timestamps do not advance)"
        if check["untimed_increments"]
        else ""
    )
    return (
        f"odometry: {drift}{check['implausible_count']} increments over "
        f"{check['max_speed_m_s']:g} m/s or {check['max_turn_rate_rad_s']:g} rad/s"
        f"{named}{untimed}"
    )


def finetune_lines(record: Mapping[str, Any], scans: int, model: Path, card: Path) -> list[str]:
    """A fine-tuning run (``record``, :func:`~pfnets.robot.log_finetune.finetune_log`'s, on
    a log of ``scans`` scans) in a few lines, with the model file and card it wrote."""
    r = record
    return [
        f"fine-tuned {r['source']} on the first {r['training_scans']} of {scans} scans of "
        f"{r['log']} ({r['seconds']:.0f} s; loss {r['loss_first']:.3f} -> {r['loss_last']:.3f}); "
        f"observation_scale {r['observation_scale']:g} chosen on those scans"
        + (
            f"; labels: the {r['teacher']['model']} filter's poses on {r['trained_scans']} "
            f"settled scans"
            if r.get("teacher")
            else ""
        ),  # fmt: skip
        f"model: {model}",
        f"card: {card}",
    ]
