#!/usr/bin/env bash
# Set up a virtual environment from scratch (if missing), lint, type-check and run the
# test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
.venv/bin/ruff check src tests
.venv/bin/mypy  # src/pfnets, configured in pyproject.toml ([tool.mypy])
.venv/bin/python -m pytest -q "$@"
