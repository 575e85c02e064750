#!/usr/bin/env bash
# Create .venv beside this checkout and install uav-traj with its pinned dependencies.
# Idempotent: a second run only installs what is missing.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$python" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check --upgrade pip 'setuptools<80' wheel
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements.txt
.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
# pip -e installs no data_files: register uav_synth and uav_predict in the venv's ament index
# (markers, share/<package>/{package.xml,launch,config}, lib/<package>/<executable>)
.venv/bin/python -m launch_scripts.install_index --prefix "$root/.venv"
echo "uav-traj is installed in $root/.venv (ros2 run / ament_index: AMENT_PREFIX_PATH=$root/.venv)"
