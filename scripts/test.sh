#!/usr/bin/env bash
# Run ruff, mypy and the whole test suite (sets up .venv first if it or a tool is missing).
# The tests run in parallel, one pytest-xdist worker per core (PYTEST_WORKERS=N to choose,
# PYTEST_WORKERS=0 for one process); arguments go to pytest (docs/DEVELOPING.md).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
{ [ -x .venv/bin/pytest ] && [ -x .venv/bin/mypy ] && .venv/bin/python -c 'import xdist' 2>/dev/null; } \
  || bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/mypy
# loadfile: a test file stays on one worker, so its module fixtures are built once
.venv/bin/python -m pytest -n "${PYTEST_WORKERS:-auto}" --dist loadfile "$@"
