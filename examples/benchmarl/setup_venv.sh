#!/usr/bin/env bash
# The BenchMARL example's own virtual environment. It sees every package of the Python that runs
# this script (fleetbench and its plugins, torch, numpy, ...; also when that Python is itself a
# venv, which --system-site-packages would not give) and adds BenchMARL with its pins
# (requirements.txt), which shadow fleetbench's torchrl/tensordict there only.
# Usage: bash examples/benchmarl/setup_venv.sh [VENV]     (default: .venv-benchmarl at the repo root)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${1:-$here/../../.venv-benchmarl}"
python -m venv --clear "$venv"
child="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
# the parent's site directories, processed as site dirs (their .pth files too: editable installs),
# after the venv's own, so that the pins below win
python - "$child/_fleetbench_parent.pth" <<'PY'
import site, sys
dirs = [d for d in site.getsitepackages() + [site.getusersitepackages()] if d]
open(sys.argv[1], "w").write("import site; " + "; ".join(f"site.addsitedir({d!r})" for d in dirs) + "\n")
PY
"$venv/bin/python" -m pip install -q --no-deps -r "$here/requirements.txt"
"$venv/bin/python" -m pip install -q --no-deps -e "$here"
"$venv/bin/python" -c "import benchmarl, torchrl, fleetbench_benchmarl, fleetbench.scenarios; print('benchmarl', benchmarl.__version__, 'torchrl', torchrl.__version__)"
