#!/usr/bin/env bash
# Run ruff, mypy and the whole test suite (sets up .venv first if it or a tool is missing).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
{ [ -x .venv/bin/pytest ] && [ -x .venv/bin/mypy ]; } || bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/mypy
.venv/bin/python -m pytest "$@"
