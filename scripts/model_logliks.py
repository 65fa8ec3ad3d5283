"""Log-likelihoods of every shipped model and every committed model file on one fixed batch.

A restructuring must not change what a model file computes. This script loads each
shipped model (by name) and each ``model*.pt`` under ``results/``, casts it to float64
(the numba kernel of the fast PF-net reads float32 inputs: its path is recorded as it
runs), and scores seeded particles against seeded readings of the model's sensors on
two simple maps. It records the sha256 of every (B, K) float64 array:

    python scripts/model_logliks.py --out before.json
    python scripts/model_logliks.py --out after.json --compare before.json

``--compare`` prints ``same`` or ``DIFF`` per file and exits 1 on any difference.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from importlib import resources
from pathlib import Path

import torch

from pfnets.localization import MapBatch, load_model

ROOT = Path(__file__).resolve().parents[1]
K = 16


def _maps() -> MapBatch:
    """Two closed rooms (100 x 120 and 90 x 110 pixels of 10 cm) with a partition."""
    maps = torch.zeros(2, 1, 100, 120, dtype=torch.float64)
    sizes = []
    for b in range(2):
        h, w = 100 - 10 * b, 120 - 10 * b
        room = maps[b, :, :h, :w]
        room[:, :6], room[:, -6:], room[:, :, :6], room[:, :, -6:] = 1.0, 1.0, 1.0, 1.0
        room[:, : h // 2, w // 2 - 3 : w // 2 + 3] = 1.0
        sizes.append((h, w))
    return MapBatch(
        maps, torch.tensor(sizes), torch.full((2,), 0.1, dtype=torch.float64), torch.zeros(2, 2)
    )


def _readings(sensors: tuple[str, ...], g: torch.Generator) -> dict[str, torch.Tensor]:
    shapes = {"rgb": (2, 3, 56, 56), "depth": (2, 1, 56, 56), "lidar": (2, 54), "lidar_w": (2, 54)}
    scale = {"rgb": 255.0, "depth": 5.0, "lidar": 6.0, "lidar_w": 6.0}
    out = {}
    for name in sensors:
        x = torch.rand(shapes[name], generator=g, dtype=torch.float64) * scale[name]
        out[name] = x.round() if name == "rgb" else x
    return out


def logliks(path: Path) -> dict[str, object]:
    model, _ = load_model(path)
    model = model.double()
    g = torch.Generator().manual_seed(0)
    maps = _maps()
    xy = 0.7 + torch.rand(2, K, 2, generator=g, dtype=torch.float64) * 8.0
    theta = (torch.rand(2, K, 1, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    states = torch.cat([xy, theta], -1)
    readings = _readings(tuple(model.sensors), g)
    with torch.no_grad():
        ll = model.observation_model(maps)(states, readings).double().contiguous()
    return {
        "sha256": hashlib.sha256(ll.numpy().tobytes()).hexdigest(),
        "values": ll.flatten().tolist(),
    }


def model_files() -> dict[str, Path]:
    shipped = Path(str(resources.files("pfnets") / "models"))
    files = {p.stem: p for p in sorted(shipped.glob("*.pt"))}
    files |= {str(p.relative_to(ROOT)): p for p in sorted((ROOT / "results").rglob("model*.pt"))}
    return files


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--compare", type=Path)
    a = p.parse_args(argv)
    result = {name: logliks(path) for name, path in model_files().items()}
    a.out.write_text(json.dumps(result, indent=1))
    if a.compare is None:
        return 0
    before = json.loads(a.compare.read_text())
    bad = 0
    for name in sorted(set(result) | set(before)):
        same = (
            name in result and name in before and result[name]["sha256"] == before[name]["sha256"]
        )
        bad += not same
        print(f"{name:50s} {'same' if same else 'DIFF'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
