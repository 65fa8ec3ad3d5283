"""A fixed subset of ``pfnets localize`` runs on the shipped laser logs, recorded exactly.

Restructurings must not change what localization computes. This script runs four
``pfnets localize`` runs (the likelihood field tracking on ACES, the beam model
tracking on MIT CSAIL, a global start with K = 20,000 on freiburg-079, and the
learned filter fine-tuned on ACES) and records the sha256 of every per-scan
estimate (the CSV without its timing column) and the run's figures:

    python scripts/fixed_localize.py --out after.json --compare before.json
    python scripts/fixed_localize.py --src OLD_CHECKOUT/src --out before.json

``--src`` runs the code of another checkout (its ``src`` folder on PYTHONPATH).
``--compare`` prints ``same`` or ``DIFF`` per run and exits 1 on any difference.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOGS = ROOT / "examples" / "radish"
RUNS: dict[str, list[str]] = {
    "aces-likelihood-field-tracking": ["--map", "aces.yaml", "--log", "aces-corrected.log.gz"],
    "csail-beam-tracking": ["--map", "csail.yaml", "--log", "csail-corrected.log.gz",
                            "--model", "beam"],
    "freiburg-079-likelihood-field-global-20000": [
        "--map", "freiburg-079.yaml", "--log", "freiburg-079-corrected.log.gz",
        "--init", "global", "--particles", "20000", "--seed", "0"],
    "aces-pfnet-finetuned": ["--map", "aces.yaml", "--log", "aces-corrected.log.gz",
                             "--model", str(ROOT / "results/radish/pfnet/aces/model.pt"),
                             "--particles", "1000"],
}  # fmt: skip
FIGURES = ("mean_error_m", "p95_error_m", "converged_at_scan", "scored_scans")


def run_one(name: str, src: Path, out: Path) -> dict[str, object]:
    args = [a if not a.endswith((".yaml", ".gz")) else str(LOGS / a) for a in RUNS[name]]
    env = {**os.environ, "PYTHONPATH": str(src)}
    cmd = [sys.executable, "-m", "pfnets.cli", "localize", *args, "--out", str(out), "--json"]
    done = subprocess.run(cmd, env=env, cwd=out.parent, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{name}: pfnets localize failed:\n{done.stderr}")
    report = json.loads(done.stdout.strip().splitlines()[-1])
    rows = list(csv.reader((out / "localize.csv").open()))
    keep = [i for i, column in enumerate(rows[0]) if column != "ms"]
    text = "\n".join(",".join(row[i] for i in keep) for row in rows)
    return {
        "sha256": hashlib.sha256(text.encode()).hexdigest(),
        **{k: report[k] for k in FIGURES if k in report},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--compare", type=Path)
    p.add_argument("--src", type=Path, default=ROOT / "src", help="the pfnets source to run")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        result = {n: run_one(n, a.src.resolve(), Path(tmp) / n) for n in RUNS}
    a.out.write_text(json.dumps(result, indent=1) + "\n")
    if a.compare is None:
        return 0
    before = json.loads(a.compare.read_text())
    bad = [n for n in result if before.get(n, {}).get("sha256") != result[n]["sha256"]]
    for name in result:
        print(f"{name:45s} {'DIFF' if name in bad else 'same'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
