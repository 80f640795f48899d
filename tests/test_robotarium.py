"""The Robotarium facade: a classic testbed script runs unchanged on it."""

import numpy as np
import pytest

from fleetbench.scenarios.robotarium import (Robotarium, create_clf_unicycle_position_controller,
                                  create_unicycle_barrier_certificate_with_boundary)


def test_classic_testbed_script_runs_unchanged():
    n = 6
    x0 = np.array([[-1.0, -0.5, 0.0, 0.5, 1.0, 0.0], [0.0, 0.3, -0.3, 0.3, 0.0, 0.6], np.zeros(n)])
    goals = np.array([[1.0, 0.5, 0.0, -0.5, -1.0, 0.0], [0.0, -0.3, 0.3, -0.3, 0.0, -0.6]])
    r = Robotarium(number_of_robots=n, show_figure=False, initial_conditions=x0, sim_in_real_time=False)
    clf = create_clf_unicycle_position_controller()
    cert = create_unicycle_barrier_certificate_with_boundary()
    for _ in range(1500):
        x = r.get_poses()
        dxu = cert(clf(x, goals), x)
        r.set_velocities(np.arange(n), dxu)
        r.step()
    x = r.get_poses()
    r.call_at_scripts_end()
    assert r.errors == {"collision": 0, "boundary": 0}
    arrived = np.linalg.norm(x[:2] - goals, axis=0) <= 0.05
    assert arrived.sum() >= n - 1  # crossing swaps mostly complete


def test_get_poses_and_step_must_alternate():
    r = Robotarium(number_of_robots=2, initial_conditions=np.array([[0.0, 0.5], [0.0, 0.0], [0.0, 0.0]]))
    r.get_poses()
    with pytest.raises(AssertionError):
        r.get_poses()
    r.step()
    with pytest.raises(AssertionError):
        r.step()


def test_step_clips_wheel_speeds_like_the_testbed():
    r = Robotarium(number_of_robots=1, initial_conditions=np.array([[0.0], [0.0], [0.0]]))
    r.get_poses()
    r.set_velocities([0], np.array([[1.0], [0.0]]))  # 1 m/s asked, 0.2 m/s is the wheel limit
    r.step()
    np.testing.assert_allclose(r.get_poses()[0, 0], 0.033 * 0.2)
