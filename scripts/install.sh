#!/usr/bin/env bash
# Create .venv and install pfnets with its test tools. On machines that carry the
# local CPU wheel of torch 2.13.0 (/opt/wheels) it is taken from there, so pip never
# pulls a multi-GB CUDA build; elsewhere any torch >= 2.2 already installed is kept.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  # Here pip resolves this pin to the CPU wheel on disk; elsewhere install the torch
  # build you want first and this step is skipped.
  .venv/bin/pip install -q "torch==2.13.0"
fi
.venv/bin/pip install -q -e ".[dev]"
