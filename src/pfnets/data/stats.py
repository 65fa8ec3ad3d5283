"""Summary statistics of a generated dataset, per split (``pfnets data stats``)."""

from __future__ import annotations

from pathlib import Path

from pfnets.data.config import SPLITS
from pfnets.data.files import DatasetError, open_house_file
from pfnets.world.plan import FloorPlan

__all__ = ["dataset_stats", "stats_markdown"]


def dataset_stats(root: str | Path) -> dict:
    """Houses, rooms, trajectories, steps, areas and bytes per step, per split and overall.

    Reads each house file's attributes and floor plan only (no sensor data).
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset directory")
    out: dict = {"root": str(root), "splits": {}}
    # Counts (int) and, once filled in, means and ratios (float).
    totals: dict[str, int | float] = {
        "houses": 0,
        "rooms": 0,
        "trajectories": 0,
        "steps": 0,
        "bytes": 0,
    }
    building, room = [], []
    for split in SPLITS:
        files = sorted((root / split).glob("house-*.h5"))
        if not files:
            continue
        s: dict[str, int | float] = {
            "houses": 0,
            "rooms": 0,
            "trajectories": 0,
            "steps": 0,
            "bytes": 0,
        }
        b_areas, r_areas = [], []
        for path in files:
            with open_house_file(path) as f:
                plan = FloorPlan.from_json(bytes(f["plan"][()]).decode())
                n, t = f["poses"].shape[:2]
            s["houses"] += 1
            s["rooms"] += len(plan.rooms)
            s["trajectories"] += n
            s["steps"] += n * t
            s["bytes"] += path.stat().st_size
            b_areas.append(plan.building_area)
            r_areas += [r.rect.area for r in plan.rooms]
        s["mean_building_area_m2"] = round(sum(b_areas) / len(b_areas), 2)
        s["mean_room_area_m2"] = round(sum(r_areas) / len(r_areas), 2)
        s["bytes_per_step"] = round(s["bytes"] / s["steps"], 1) if s["steps"] else 0.0
        out["splits"][split] = s
        for k in totals:
            totals[k] += s[k]
        building += b_areas
        room += r_areas
    if not out["splits"]:
        raise DatasetError(f"{root}: no house files under train/, valid/ or test/")
    totals["mean_building_area_m2"] = round(sum(building) / len(building), 2)
    totals["mean_room_area_m2"] = round(sum(room) / len(room), 2)
    totals["bytes_per_step"] = round(totals["bytes"] / totals["steps"], 1)
    out.update(totals)
    return out


def stats_markdown(stats: dict) -> str:
    """A Markdown table of :func:`dataset_stats`'s result."""
    cols = [
        "houses",
        "rooms",
        "trajectories",
        "steps",
        "mean_building_area_m2",
        "mean_room_area_m2",
        "bytes_per_step",
    ]
    heads = ["houses", "rooms", "trajectories", "steps", "building m^2", "room m^2", "bytes/step"]
    lines = ["| split | " + " | ".join(heads) + " |", "|---" * (len(cols) + 1) + "|"]
    rows = [(name, s) for name, s in stats["splits"].items()] + [("all", stats)]
    for name, s in rows:
        lines.append(f"| {name} | " + " | ".join(str(s[c]) for c in cols) + " |")
    return "\n".join(lines)
