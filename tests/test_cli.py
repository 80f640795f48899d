"""The command line: the demo writes its picture; bad input is one line and exit code 2."""

import json
import subprocess
import sys

import pytest

from bench.cli import main


def test_demo_writes_metrics_and_png(tmp_path, capsys):
    assert main(["demo", "--scenario", "navigation-n4", "--seed", "0", "--out", str(tmp_path)]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["goal_completion"] == 1.0 and metrics["collisions"] == 0
    png = tmp_path / "demo_navigation-n4_seed0.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("argv,needle", [
    (["demo", "--scenario", "navigation-n99"], "scenario: unknown name"),
])
def test_bad_input_exit_code_2_one_line(argv, needle):
    proc = subprocess.run([sys.executable, "-m", "bench.cli", *argv], capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0]


def test_list_shows_scenarios(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "navigation-n4" in out and "navigation-n14" in out and "substeps=30" in out


def test_energy_calibrate_orders_capacities(capsys):
    """More capacity: the random policy depletes less and go-to-goal ends higher (docs/energy.md 4)."""
    for drain, caps in (("motion", ["40", "55"]), ("total", ["110", "135"])):
        assert main(["energy", "calibrate", "--drain", drain, "--capacity", *caps, "--episodes", "16"]) == 0
        rows = json.loads(capsys.readouterr().out)["rows"]
        assert [r["capacity_J"] for r in rows] == [float(c) for c in caps]
        assert rows[0]["random_depletion_rate"] > 0.5 > rows[1]["random_depletion_rate"]
        assert rows[0]["go_to_goal_mean_battery"] < rows[1]["go_to_goal_mean_battery"]
        assert all(r["go_to_goal_depletion_events"] == 0 for r in rows)
