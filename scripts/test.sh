#!/usr/bin/env bash
# Run the linters and the whole test suite (sets up .venv first if it is missing).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
[ -x .venv/bin/pytest ] || bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/python -m pytest "$@"
