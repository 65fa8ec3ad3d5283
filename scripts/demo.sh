#!/usr/bin/env bash
# Set up a virtual environment from scratch (if missing) and run the main demo.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
.venv/bin/pfnets demo "$@"
