"""The speed check's table: results/speed/one-room/*.json -> results/speed/one-room.md.

Each row: the run's seconds (``pfnets evaluate``'s ``seconds``, two worker processes,
model loading excluded) against the tables' aim of 300 s, and its success rate and
RMSE beside those of the same model's cell in table (b) (measured before the volume
cache; the two differ by float rounding turned into other particle sets).
"""

from __future__ import annotations

import json
from pathlib import Path

from pfnets.atomic import atomic_write_text

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "results/speed/one-room"
CELLS = ROOT / "results/experiments/b"
AIM_S = 300.0
SENSORS = {"rgb": "rgb", "depth": "depth", "rgbd": "rgbd", "lidar": "lidar", "lidar-w": "lidar_w"}


def cell_of(name: str) -> Path:
    """The table (b) cell of a model file's name (staged-S, hf-net-staged-S, hf-net-e2e-S)."""
    for prefix, row in (("hf-net-staged-", "hf-staged"), ("hf-net-e2e-", "hf-e2e"),
                        ("staged-", "pfnet")):  # fmt: skip
        if name.startswith(prefix):
            return CELLS / row / SENSORS[name[len(prefix) :]] / "cell.json"
    raise SystemExit(f"{name}: not a model of the tables (staged-*, hf-net-staged-*, hf-net-e2e-*)")


def main() -> None:
    lines = [
        "| model | seconds (aim 300) | success, this run | success, table (b) "
        "| RMSE cm, this run / table (b) |",
        "|---|---|---|---|---|",
    ]
    for path in sorted(RUNS.glob("*.json")):
        run = json.loads(path.read_text())
        cell = json.loads(cell_of(path.stem).read_text())["metrics"]
        mark = "" if run["seconds"] <= AIM_S else " (over)"
        lines.append(
            f"| `{path.stem}` | {run['seconds']:.0f}{mark} | {100 * run['success_rate']:.1f} % "
            f"| {100 * cell['success_rate']:.1f} % | {run['rmse_cm']:.1f} / {cell['rmse_cm']:.1f} |"
        )
    text = "\n".join(lines) + "\n"
    atomic_write_text(ROOT / "results/speed/one-room.md", text)
    print(text, end="")


if __name__ == "__main__":
    main()
