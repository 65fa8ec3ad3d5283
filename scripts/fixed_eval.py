"""A fixed evaluation of every shipped model and both classical filters, per step.

Restructurings must not change what a model computes. This script generates one
small seeded dataset, runs each shipped model (and the classical filters at
explicit settings) on tracking and one-room with fixed seeds, and records every
estimate exactly (hex digests of the float64 arrays plus the per-step errors at
full precision). Run it before and after a change and compare:

    python scripts/fixed_eval.py --out before.json
    python scripts/fixed_eval.py --out after.json --compare before.json

``--compare`` exits 1 and names the model when any estimate differs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

import pfnets.evaluate as ev
from pfnets.data.config import SplitConfig, preset
from pfnets.data.generate import generate_dataset

#: The shipped models, and the classical filters at explicit (not default) settings
#: so that a change of defaults does not show up as a change of behaviour.
RUNS: dict[str, tuple[str, tuple[str, ...]]] = {
    "floorplan-depth-depth": ("floorplan-depth-depth", ()),
    "floorplan-depth-rgb": ("floorplan-depth-rgb", ()),
    "staged-depth": ("staged-depth", ()),
    "staged-lidar-w": ("staged-lidar-w", ()),
    "staged-rgb": ("staged-rgb", ()),
    "beam": ("beam", ("sigma_hit=1.2", "combine=amcl")),
    "likelihood-field": ("likelihood-field", ("sigma_hit=0.4", "combine=amcl")),
}
TASKS = {"tracking": {"particles": 100, "steps": 8}, "one-room": {"particles": 300, "steps": 8}}


def make_data(root: Path) -> None:
    config = replace(
        preset("tiny"),
        train=SplitConfig(0, 0, 8),
        valid=SplitConfig(0, 0, 8),
        test=SplitConfig(2, 3, 8),
    )
    generate_dataset(root, config, seed=11, workers=1, progress=False)


def run_one(name: str, data: Path) -> dict:
    from pfnets.localization import open_model

    source, overrides = RUNS[name]
    model = open_model(source, overrides) if overrides else source
    captured: list[np.ndarray] = []
    original = ev.localization_metrics

    def capture(estimates, poses, *a, **k):  # type: ignore[no-untyped-def]
        captured.append(np.asarray(estimates, dtype=np.float64))
        return original(estimates, poses, *a, **k)

    out = {}
    ev.localization_metrics = capture  # the estimates pass through here, unrounded
    try:
        for task, settings in TASKS.items():
            captured.clear()
            config = ev.task_config(task, max_trajectories=6, batch_size=3, **settings)
            ev.evaluate(model, data, config, progress=False)
            pf = captured[0]
            out[task] = {
                "sha256": hashlib.sha256(np.ascontiguousarray(pf).tobytes()).hexdigest(),
                "estimates": pf.round(9).tolist(),
            }
    finally:
        ev.localization_metrics = original
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--compare", type=Path)
    p.add_argument("--data", type=Path, help="reuse a dataset made by an earlier run")
    p.add_argument("--only", nargs="*", default=list(RUNS))
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        data = a.data or Path(tmp) / "data"
        if not (data / "test").exists():
            make_data(data)
        result = {name: run_one(name, data) for name in a.only}
    a.out.write_text(json.dumps(result))
    if a.compare is None:
        return 0
    before = json.loads(a.compare.read_text())
    bad = []
    for name, tasks in result.items():
        for task, r in tasks.items():
            ref = before[name][task]
            if r["sha256"] != ref["sha256"]:
                diff = np.abs(np.array(r["estimates"]) - np.array(ref["estimates"])).max()
                bad.append(f"{name} {task}: estimates differ (max abs {diff:.3g})")
            print(f"{name:18s} {task:9s} {'same' if r['sha256'] == ref['sha256'] else 'DIFF'}")
    for line in bad:
        print(line, file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
