"""The BenchMARL example plugin (examples/benchmarl), whose pins (torchrl<0.12) differ from
fleetbench's, runs its tests in its own virtual environment, made by
``bash examples/benchmarl/setup_venv.sh`` (the README's test command does that)."""

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV_PYTHON = Path(os.environ.get("FLEETBENCH_BENCHMARL_VENV", ROOT / ".venv-benchmarl")) / "bin" / "python"


def test_benchmarl_example_in_its_own_venv():
    if not VENV_PYTHON.exists():
        if os.environ.get("CI"):
            pytest.fail(f"{VENV_PYTHON} is missing: CI runs examples/benchmarl/setup_venv.sh first")
        pytest.skip(f"no BenchMARL venv at {VENV_PYTHON.parent.parent} (bash examples/benchmarl/setup_venv.sh)")
    proc = subprocess.run([str(VENV_PYTHON), "-m", "pytest", "-p", "no:cacheprovider", "-p", "no:warnings", "-x",
                           str(ROOT / "examples" / "benchmarl" / "tests")], capture_output=True, text=True,
                          cwd=ROOT, timeout=900)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert " passed" in proc.stdout and "skipped" not in proc.stdout, proc.stdout[-2000:]
