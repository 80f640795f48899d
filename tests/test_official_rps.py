"""The rps shim against the official classic simulator (``robotarium-python-simulator==0.0.0``,
the ``test`` extra), function by function, and exported policies run on both.

The official package is the reference: where the shim differs, the difference is the documented
one (wheel saturation in ``step``) and a test pins it down.
"""

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

import fleetbench.scenarios.robotarium as shim
from fleetbench.bench.export import SHIM, export_policy, official_rps_available
from fleetbench.bench.export import testbed_run as run_testbed
from fleetbench.scenarios.fleet import ROBOTARIUM, FleetSim

if not official_rps_available():
    pytest.skip("the official classic simulator (robotarium-python-simulator) is not installed", allow_module_level=True)

import rps.robotarium as off_robotarium  # noqa: E402
import rps.robotarium_abc as off_abc  # noqa: E402
import rps.utilities.misc as off_misc  # noqa: E402
from rps.utilities.barrier_certificates import create_unicycle_barrier_certificate_with_boundary as off_cert  # noqa: E402
from rps.utilities.controllers import create_clf_unicycle_position_controller as off_clf  # noqa: E402


def test_the_official_package_is_what_is_imported():
    assert SHIM not in Path(off_robotarium.__file__).resolve().parents


def _official(n, x0):
    # the official _validate accumulates its errors in a mutable default argument, shared by every
    # Robotarium object in the process; start each comparison from an empty one
    off_abc.RobotariumABC._validate.__defaults__[0].clear()
    return off_robotarium.Robotarium(number_of_robots=n, show_figure=False, initial_conditions=x0.copy(),
                                     sim_in_real_time=False)


def _safe_scene(rng, n, half):
    while True:
        x = np.vstack([rng.uniform(-half, half, n), rng.uniform(-min(half, 0.9), min(half, 0.9), n),
                       rng.uniform(-np.pi, np.pi, n)])
        p = x[:2] + 0.05 * np.vstack([np.cos(x[2]), np.sin(x[2])])
        d = np.linalg.norm(p[:, :, None] - p[:, None, :], axis=0) + 9 * np.eye(n)
        if d.min() > 0.2 and np.all(np.abs(p[0]) < 1.55) and np.all(np.abs(p[1]) < 0.95):
            return x


def test_at_position_raises_name_error_in_both():
    x, pts = np.zeros((3, 2)), np.zeros((2, 2))
    with pytest.raises(NameError, match="poses"):
        off_misc.at_position(x, pts)
    with pytest.raises(NameError, match="poses"):
        shim.at_position(x, pts)


def test_at_pose_returns_the_nonzero_tuple_in_both():
    rng = np.random.default_rng(0)
    states = rng.uniform(-1, 1, (3, 6))
    poses = states + rng.normal(0, 0.05, (3, 6))
    a, b = off_misc.at_pose(states, poses), shim.at_pose(states, poses)
    assert isinstance(a, tuple) and isinstance(b, tuple) and len(a) == len(b) == 1
    np.testing.assert_array_equal(a[0], b[0])


def test_clf_controller_is_identical():
    rng = np.random.default_rng(1)
    for kv, kw in ((0.8, 3.0), (1.5, 1.0)):
        a, b = off_clf(linear_velocity_gain=kv, angular_velocity_gain=kw), shim.create_clf_unicycle_position_controller(kv, kw)
        for _ in range(20):
            x, g = rng.uniform(-1.5, 1.5, (3, 7)), rng.uniform(-1.5, 1.5, (2, 7))
            np.testing.assert_allclose(a(x, g), b(x, g), rtol=0, atol=1e-12)


def test_barrier_certificates_agree_within_the_official_solver_tolerance():
    """The official certificate solves its QP with cvxopt at reltol = feastol = 1e-2; the shim's is
    exact. On 60 safe random scenes (N = 2..14, cluttered and open) they agree to 0.03 m/s in v and
    0.5 rad/s in w (w amplifies the single-integrator difference by 1 / 0.05 m), medians far below."""
    rng = np.random.default_rng(0)
    oc, sc, clf = off_cert(), shim.create_unicycle_barrier_certificate_with_boundary(), off_clf()
    dv, dw = [], []
    for _ in range(60):
        n = int(rng.integers(2, 15))
        x = _safe_scene(rng, n, rng.choice([0.6, 1.0, 1.5]) if n < 7 else rng.choice([1.0, 1.5]))
        u = clf(x, rng.uniform(-1.5, 1.5, (2, n)))
        a, b = oc(u.copy(), x.copy()), sc(u.copy(), x.copy())
        dv.append(np.abs(a[0] - b[0]).max())
        dw.append(np.abs(a[1] - b[1]).max())
    assert max(dv) < 0.03 and max(dw) < 0.5, (max(dv), max(dw))
    assert np.median(dv) < 5e-3 and np.median(dw) < 0.1, (np.median(dv), np.median(dw))


def _drive(r, commands):
    out = io.StringIO()
    for dxu in commands:
        r.get_poses()
        r.set_velocities(np.arange(dxu.shape[1]), dxu.copy())
        r.step()
    x = r.get_poses()
    with contextlib.redirect_stdout(out):
        r.call_at_scripts_end()
    return x.copy(), out.getvalue()


def test_step_within_limits_moves_identically_and_prints_the_same_report():
    rng = np.random.default_rng(2)
    x0 = np.array([[-0.5, 0.0, 0.5, 1.5], [0.0, 0.0, 0.0, 0.0], [0.0, np.pi, 0.5, 0.0]])
    # within every limit: |v| <= 0.1, |w| <= 1 (wheels below 12.5 rad/s)
    cmds = [np.vstack([rng.uniform(-0.1, 0.1, 4), rng.uniform(-1, 1, 4)]) for _ in range(300)]
    cmds[10:60] = [np.array([[0.1, 0.1, 0.0, 0.1], [0.0, 0.0, 0.0, 0.0]])] * 50  # robot 3 leaves the arena
    a, ra = _drive(_official(4, x0), cmds)
    b, rb = _drive(shim.Robotarium(number_of_robots=4, initial_conditions=x0.copy()), cmds)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    assert ra == rb
    assert "approximately 10 real seconds" in ra and "outside the boundaries" in ra


def test_error_counts_match_collisions_and_actuator_limits():
    x0 = np.array([[-0.3, 0.3, 0.0], [0.0, 0.0, 0.6], [0.0, np.pi, 0.0]])
    cmds = [np.array([[0.15, 0.15, 0.0], [0.0, 0.0, 0.0]])] * 60  # robots 0 and 1 drive into each other
    cmds += [np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 3.0]])] * 5  # robot 2 over its wheel limit
    a, ra = _drive(_official(3, x0), cmds)
    b, rb = _drive(shim.Robotarium(number_of_robots=3, initial_conditions=x0.copy()), cmds)
    assert ra == rb, (ra, rb)
    assert "robots collided" in ra and "actuator limits were exceeded" in ra


def test_the_documented_difference_wheel_saturation():
    """set_velocities clips v and w component-wise in both; only the shim then saturates wheels."""
    x0 = np.zeros((3, 1))
    cmd = np.array([[0.5], [2.0]])  # v over 0.2 m/s and wheels over 12.5 rad/s
    a, _ = _drive(_official(1, x0), [cmd])
    b, _ = _drive(shim.Robotarium(number_of_robots=1, initial_conditions=x0.copy()), [cmd])
    dt = 0.033
    np.testing.assert_allclose(a[:, 0], [dt * 0.2, 0.0, dt * 2.0], atol=1e-12)  # component clip only
    v, w = FleetSim(ROBOTARIUM).clip_wheels(np.array([[0.2, 2.0]]))[0]
    np.testing.assert_allclose(b[:, 0], [dt * v, 0.0, dt * w], atol=1e-12)
    assert v < 0.2


def test_get_poses_is_the_live_array_and_alternates_with_step_in_both():
    x0 = np.array([[0.0], [0.0], [0.0]])
    for r in (_official(1, x0), shim.Robotarium(number_of_robots=1, initial_conditions=x0.copy())):
        p = r.get_poses()
        with pytest.raises(AssertionError):
            r.get_poses()
        r.set_velocities([0], np.array([[0.1], [0.0]]))
        r.step()
        with pytest.raises(AssertionError):
            r.step()
        assert p[0, 0] == pytest.approx(0.033 * 0.1)  # updated in place


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    d = tmp_path_factory.mktemp("exports")
    return {n: export_policy(f"pretrained:navigation-n{n}", d / f"n{n}")["export"] for n in (4, 7)}


@pytest.mark.parametrize("n,episodes", [(4, 3), (7, 1)])
def test_exported_policy_runs_unchanged_on_the_official_simulator(exports, n, episodes):
    """The same script, seeds and layouts on both: safety must match exactly; goal completion within
    0.25 (the solvers differ, so trajectories agree on average, not step for step)."""
    off = run_testbed(exports[n], seed=3, episodes=episodes, official=True)
    ours = run_testbed(exports[n], seed=3, episodes=episodes)
    assert off["simulator"] == "official" and ours["simulator"] == "shim"
    assert off["episodes"] == ours["episodes"] == episodes and off["robots"] == n
    for key in ("collisions", "boundary_violations", "depletion_events"):
        assert off[key] == ours[key] == 0, key
    assert abs(off["goal_completion"] - ours["goal_completion"]) <= 0.25
    assert off["testbed"]["errors"] == {"boundary": 0, "collision": 0, "actuator": 0}
    # the validator's own verdict (centres within 0.11 m count as collisions), resets included
    assert any("No errors in your simulation!" in ln for ln in off["testbed_output"]), off["testbed_output"]
    assert off["testbed"]["estimate_s"] == int(np.ceil(off["iterations"] * 0.033))
    # between episodes the robots are brought to the next start and the script stops there
    assert all(0 < k < 3000 for k in off["reset_iterations"])


def test_cli_testbed_run_official_prints_what_the_simulator_prints(exports):
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "fleetbench", "testbed", "run", exports[4], "--official", "--episodes", "1"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "##### DEBUG OUTPUT #####" in p.stderr and "real seconds when deployed on the Robotarium" in p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["simulator"] == "official" and res["testbed"]["estimate_s"] > 0


def test_compare_writes_the_data_and_the_figure8_table9_analogues(tmp_path):
    from fleetbench.analysis.deploy import make_deploy_outputs, read_compare
    from fleetbench.bench.deploy import deploy_compare, write_compare

    data = deploy_compare(["pretrained:navigation-n7"], episodes=1, seed=4, echo=lambda s: None)
    path = write_compare(data, tmp_path / "deploy.json")
    row = read_compare(path)["rows"][0]
    assert set(row) >= {"simulator", "shim", "official"} and row["num_agents"] == 7
    assert row["official"]["robot_trials"] == row["shim"]["robot_trials"] == 7
    files = make_deploy_outputs(read_compare(path), tmp_path / "figs")
    names = {Path(f).name for f in files}
    assert {"fig8_deploy.png", "fig8_deploy.md", "table9_deploy.md"} <= names
    t9 = (tmp_path / "figs" / "table9_deploy.md").read_text()
    assert "Total robot-trials | 7" in t9 and "Depletion events" in t9
