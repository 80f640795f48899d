#!/usr/bin/env bash
# The BenchMARL example's own virtual environment: it sees the packages of the Python that runs
# this script (fleetbench, torch, numpy, ...) and adds BenchMARL with its pins, which shadow
# fleetbench's torchrl/tensordict there only. Usage: bash examples/benchmarl/setup_venv.sh [VENV]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${1:-$here/../../.venv-benchmarl}"
python -m venv --system-site-packages "$venv"
"$venv/bin/python" -m pip install -q --no-deps -r "$here/requirements.txt"
"$venv/bin/python" -m pip install -q --no-deps -e "$here"
"$venv/bin/python" -c "import benchmarl, torchrl, fleetbench_benchmarl; print('benchmarl', benchmarl.__version__, 'torchrl', torchrl.__version__)"
