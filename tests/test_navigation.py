"""The batched navigation environment: safety, determinism, batching, the scripted policy, bad input."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleetbench import scenarios
import fleetbench.scenarios.cbf as cbf
from fleetbench.scenarios import ConfigError
from fleetbench.scenarios.fleet import ROBOTARIUM, FleetSim, IterationStats
from fleetbench.scenarios.policies import GoToGoal, random_actions


def _min_centre_distance(poses):
    d = np.linalg.norm(poses[:, :, None, :2] - poses[:, None, :, :2], axis=-1)
    n = poses.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    return d.min()


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.sampled_from([4, 7, 14]), seed=st.integers(0, 2**31 - 1), bias=st.integers(0, 4))
def test_random_actions_never_collide_or_leave_the_arena(n, seed, bias):
    """Random (and wall-seeking, biased) actions: the testbed's checks never fire, at any iteration."""
    env = scenarios.make(f"navigation-n{n}", num_envs=4, seed=seed)
    rng = np.random.default_rng(seed)
    r = env.reset()
    for _ in range(40):
        a = random_actions(rng, r.action_mask)
        a = np.where(rng.random(a.shape) < 0.5, bias, a)  # push robots into a wall or each other
        r = env.step(a)
        assert r.info["collisions"].sum() == 0
        assert r.info["boundary_violations"].sum() == 0
        assert r.info["solver_brakes"].sum() == 0
        assert _min_centre_distance(env.poses) >= ROBOTARIUM.robot_diameter  # the testbed's rule: bodies apart
        x_min, x_max, y_min, y_max = ROBOTARIUM.arena
        assert (env.poses[..., 0] >= x_min).all() and (env.poses[..., 0] <= x_max).all()
        assert (env.poses[..., 1] >= y_min).all() and (env.poses[..., 1] <= y_max).all()


def _swap_and_crowd(constants, num_envs=64, n=14, seed=0):
    """The hardest encounters for the certificate: every robot drives to another's start (head-on
    and back-to-back meetings, reversing into each other), then all to the arena centre. Returns the
    smallest centre distance over every iteration and the official rule's count (centres < 0.11 m)."""
    from fleetbench.scenarios.cbf import pairs
    from fleetbench.scenarios import spaced_points

    rng = np.random.default_rng(seed)
    starts = np.array([spaced_points(rng.uniform([-1.4, -0.8], [1.4, 0.8], (2000, 2)), n, 0.3) for _ in range(num_envs)])
    x, y, th = starts[..., 0].copy(), starts[..., 1].copy(), rng.uniform(-np.pi, np.pi, (num_envs, n))
    perm = np.array([rng.permutation(n) for _ in range(num_envs)])
    tx, ty = np.take_along_axis(x, perm, 1), np.take_along_axis(y, perm, 1)
    fleet, stats = FleetSim(constants), IterationStats.zeros(num_envs)
    i, j = pairs(n)
    least = np.inf
    for k in range(30 * 40):
        if k == 600:
            tx, ty = np.zeros_like(tx), np.zeros_like(ty)
        dx, dy = tx - x, ty - y
        d = np.maximum(np.hypot(dx, dy), 1e-9)
        s = np.minimum(0.2, d) / d  # a waypoint 0.2 m toward the target, as an action sets
        x, y, th, _, _ = fleet.iterate(x, y, th, x + dx * s, y + dy * s, stats)
        least = min(least, np.sqrt((x[:, i] - x[:, j]) ** 2 + (y[:, i] - y[:, j]) ** 2).min())
    return least, int(stats.collisions.sum())


def test_the_physical_certificate_keeps_bodies_apart_where_the_classic_one_does_not():
    """The certificate keeps projected points r_s apart, so centres r_s - 2 l apart: 0.12 m for the
    physical one (>= the 0.11 m diameter the official validator checks), 0.07 m for the classic."""
    from fleetbench.scenarios.fleet import CERTIFICATES, robotarium_constants

    phys = CERTIFICATES["physical"]
    assert phys["safety_radius"] - 2 * phys["projection_distance"] >= ROBOTARIUM.robot_diameter
    least, hits = _swap_and_crowd(robotarium_constants("physical"))
    assert hits == 0 and least >= ROBOTARIUM.robot_diameter, least
    least_c, hits_c = _swap_and_crowd(robotarium_constants("classic"))
    assert hits_c > 0 and least_c < ROBOTARIUM.robot_diameter, least_c  # the count sees what the rule forbids
    env = scenarios.make("navigation-n4", certificate="classic")
    assert env.fleet.c.projection_distance == 0.05 and env.fleet.c.safety_radius == 0.17


def test_result_fields_shapes_and_dtypes():
    env = scenarios.make("navigation-n7", num_envs=3, seed=0)
    r = env.reset()
    assert r.obs.shape == (3, 7, 13) and r["obs"] is r.obs
    assert r.state.shape == (3, 7, env.state_dim)
    assert r.action_mask.shape == (3, 7, 5) and r.action_mask.dtype == bool and r.action_mask[..., 0].all()
    r = env.step(np.zeros((3, 7), dtype=int))
    assert set(r.reward_terms) >= {"task"} and r.reward_terms["task"].shape == (3, 7)
    assert r.cost.shape == (3, 7) and r.terminated.shape == (3,) and r.truncated.shape == (3,)
    for k in ("collisions", "boundary_violations", "solver_fallbacks", "solver_brakes"):
        assert r.info[k].shape == (3,)
    assert env.poses.shape == (3, 7, 3) and env.battery.shape == (3, 7)
    assert env.num_agents == 7 and env.num_envs == 3
    # observation layout: pose, goal displacement, own battery, fleet batteries
    np.testing.assert_allclose(r.obs[..., :3], env.poses, atol=1e-6)
    np.testing.assert_allclose(r.obs[..., 3:5], env.goals - env.poses[..., :2], atol=1e-6)
    np.testing.assert_allclose(r.reward_terms["task"], -np.linalg.norm(env.goals - env.poses[..., :2], axis=-1))


def _rollout(env, actions):
    out = []
    r = env.reset()
    out.append((r.obs.copy(), None))
    for a in actions:
        r = env.step(a)
        out.append((r.obs.copy(), r.reward_terms["task"].copy(), r.terminated.copy(), r.truncated.copy(),
                    r.info["collisions"].copy()))
    return out


def test_batched_equals_separate_runs():
    """E = k batched is k separate E = 1 runs with the same per-env seeds, through autoresets."""
    k, n, steps = 3, 4, 130  # > one horizon: at least one autoreset per env
    batched = scenarios.make(f"navigation-n{n}", num_envs=k, seed=7, horizon=60)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 5, size=(steps, k, n))
    res_b = _rollout(batched, actions)
    for e in range(k):
        single = scenarios.make(f"navigation-n{n}", num_envs=1, seed=[batched.env_seeds[e]], horizon=60)
        res_s = _rollout(single, actions[:, e:e + 1])
        for t, (rb, rs) in enumerate(zip(res_b, res_s)):
            for fb, fs in zip(rb, rs):
                if fb is not None:
                    np.testing.assert_array_equal(fb[e:e + 1], fs, err_msg=f"env {e} step {t}")


def test_same_seed_same_episode_other_seed_differs():
    a = _rollout(scenarios.make("navigation-n7", num_envs=2, seed=3), np.ones((20, 2, 7), int))
    b = _rollout(scenarios.make("navigation-n7", num_envs=2, seed=3), np.ones((20, 2, 7), int))
    c = _rollout(scenarios.make("navigation-n7", num_envs=2, seed=4), np.ones((20, 2, 7), int))
    assert all(np.array_equal(x[0], y[0]) for x, y in zip(a, b))
    assert not np.array_equal(a[0][0], c[0][0])


def test_int_seed_streams_are_prefix_stable():
    assert scenarios.make("navigation-n4", num_envs=5, seed=1).env_seeds[:2] == \
        scenarios.make("navigation-n4", num_envs=2, seed=1).env_seeds


@pytest.mark.parametrize("n,seeds,finished", [(4, range(8), 8), (7, range(8), 7)])
def test_scripted_go_to_goal_reaches_every_goal(n, seeds, finished):
    """Fixed seeds. The greedy policy is no planner: over seeds 0-29 it finishes every N = 4 episode,
    29 of 30 at N = 7 (seed 2: a 78-step deadlock depletes one robot under the motion drain) and 26
    of 30 at N = 14. Every episode stays collision-free."""
    done = 0
    for seed in seeds:
        env = scenarios.make(f"navigation-n{n}", num_envs=1, seed=seed)
        policy = GoToGoal(seed=seed)
        r = env.reset()
        while True:
            r = env.step(policy(env, r.action_mask))
            if r.info["done"][0]:
                break
        ep = r.info["episode"]
        done += bool(r.terminated[0] and ep["goal_completion"][0] == 1.0)
        assert ep["collisions"][0] == 0 and ep["boundary_violations"][0] == 0
    assert done == finished


def test_planning_go_to_goal_goes_around_a_parked_robot_against_the_wall():
    """A parked robot 0.16 m from the bottom wall blocks the straight way along it: the greedy script
    pushes into it and detours into the wall for the rest of the episode (the N = 14 failure the
    planner fixes), the planner (shortest path around parked robots) arrives."""
    def arrive(plan: bool) -> int | None:
        env = scenarios.make("navigation-n4", num_envs=1, seed=0, num_agents=3)
        env.reset()
        env.poses[0] = [[-0.5, -0.86, 0.0], [0.0, -0.84, 0.0], [1.0, 0.6, 0.0]]
        env.goals[0] = [[0.5, -0.86], [0.0, -0.84], [1.0, 0.6]]
        env.parked[0] = [False, True, True]
        mask, policy = env.action_mask(), GoToGoal(seed=0, plan=plan)
        env.mask_now = mask
        for t in range(60):
            r = env.step(policy(env, mask))
            mask = r.action_mask
            if r.terminated[0]:
                return t + 1
        return None

    assert arrive(plan=False) is None
    assert arrive(plan=True) is not None


def test_parked_planner_field_is_a_detour_around_parked_robots():
    from fleetbench.scenarios.policies import ParkedPlanner

    env = scenarios.make("navigation-n4", num_envs=1, seed=0, num_agents=2)
    env.reset()
    env.poses[0] = [[-0.6, 0.0, 0.0], [0.0, 0.0, np.pi / 2]]
    env.goals[0] = [[0.6, 0.0], [0.0, 0.0]]
    env.parked[0] = [False, True]
    planner = ParkedPlanner(*env.waypoint_box, clearance=0.19)
    field = planner.update(env)[0, 0]  # robot 0's distance-to-goal field
    start = planner.node_of(env.poses[0, 0, :2])
    assert 1.2 + 1e-9 < field[start] < 1.2 + 0.4  # longer than the straight line, a short way around
    mid = planner.node_of(np.array([0.0, 0.0]))
    assert field[mid] > 3.0  # the parked robot's node costs the penalty
    # the carrot is the point 3 grid steps along the path (at most 3 diagonal cells away)
    assert np.linalg.norm(planner.carrot(env, 3)[0, 0] - env.poses[0, 0, :2]) <= 3 * 0.05 * np.sqrt(2) + 1e-9
    env.parked[0] = [False, False]  # nothing parked: the field is the straight line again (recomputed)
    field = planner.update(env)[0, 0]
    assert field[start] == pytest.approx(1.2, abs=1e-9)


def test_truncation_is_not_termination_and_final_obs_is_kept():
    env = scenarios.make("navigation-n4", num_envs=2, seed=0, horizon=5)
    r = env.reset()
    for t in range(5):
        before = env.poses.copy()
        r = env.step(np.zeros((2, 4), int))  # null: nobody moves, nobody reaches a goal
    assert r.truncated.all() and not r.terminated.any()
    np.testing.assert_allclose(r.info["final_obs"][..., :3], before, atol=1e-6)  # the finished episode
    assert not np.allclose(r.obs[..., :2], r.info["final_obs"][..., :2])  # the new episode
    assert (env.t == 0).all()


def test_fused_iteration_equals_reference_composition():
    env = scenarios.make("navigation-n7", num_envs=8, seed=1)
    env.reset()
    rng = np.random.default_rng(1)
    wp = env.poses[..., :2] + rng.normal(0, 0.3, size=(8, 7, 2))
    fleet = FleetSim(ROBOTARIUM)
    stats = IterationStats.zeros(8)
    x, y, th = (env.poses[..., k].copy() for k in range(3))
    x1, y1, th1, v, w = fleet.iterate(x, y, th, wp[..., 0].copy(), wp[..., 1].copy(), stats)
    dxu, _ = fleet.barrier(env.poses, fleet.clf(env.poses, wp))
    ref = fleet.integrate(env.poses, fleet.clip_wheels(dxu))
    np.testing.assert_allclose(np.stack([x1, y1, th1], -1), ref, atol=1e-12)


def test_injected_solver_failure_brakes_and_is_counted(monkeypatch):
    env = scenarios.make("navigation-n4", num_envs=2, seed=0)
    env.reset()
    monkeypatch.setattr(cbf, "FAST_PATH", "numpy")
    monkeypatch.setattr(cbf, "_active_set", lambda a_c, b_c, valid, uh: (uh, np.zeros(len(uh), bool)))
    monkeypatch.setattr(cbf, "_clarabel_solve", lambda *a, **k: None)
    # drive everyone at a teammate: the barrier must act, every solve "fails", every robot brakes
    env.poses[0, :, :2] = [[-0.1, 0.0], [0.1, 0.0], [-1.0, 0.5], [1.0, 0.5]]
    env.poses[0, :, 2] = [0.0, np.pi, 0.0, 0.0]
    before = env.poses[0].copy()
    r = env.step(np.array([[4, 3, 0, 0], [0, 0, 0, 0]]))
    assert r.info["solver_brakes"][0] > 0
    np.testing.assert_allclose(env.poses[0], before)  # braked the whole RL step


def test_filter_every_trades_fidelity_but_runs():
    env = scenarios.make("navigation-n7", num_envs=2, seed=0, filter_every=5)
    r = env.reset()
    r = env.step(np.ones((2, 7), int))
    assert np.isfinite(r.obs).all()


@pytest.mark.parametrize("name,overrides,field", [
    ("navigation-n99", {}, "scenario"),
    ("navigation-n7", {"num_agents": 0}, "num_agents"),
    ("navigation-n7", {"goal_radius": -0.1}, "goal_radius"),
    ("navigation-n7", {"substeps": 0}, "substeps"),
    ("navigation-n7", {"filter_every": 40}, "filter_every"),
    ("navigation-n7", {"colour": "red"}, "unknown config key"),
    ("navigation-n7", {"num_agents": 40}, "min_spacing"),
    ("navigation-n7", {"horizon": "ten"}, "horizon"),
])
def test_bad_config_is_one_line_error_naming_the_field(name, overrides, field):
    with pytest.raises(ConfigError) as exc:
        scenarios.make(name, num_envs=1, **overrides)
    msg = str(exc.value)
    assert field in msg and "\n" not in msg


def test_bad_actions_are_rejected():
    env = scenarios.make("navigation-n4", num_envs=2, seed=0)
    env.reset()
    with pytest.raises(ConfigError, match="shape"):
        env.step(np.zeros((2, 5), int))
    with pytest.raises(ConfigError, match=r"\[0, 5\)"):
        env.step(np.full((2, 4), 5))
    with pytest.raises(ConfigError, match="integers"):
        env.step(np.full((2, 4), 0.5))
    with pytest.raises(ConfigError, match="num_envs"):
        scenarios.make("navigation-n4", num_envs=0)
