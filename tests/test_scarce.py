"""The scarce navigation family (docs/scenarios.md, "Scarce navigation"): the battery constraint
binds at the optimum. Calibration targets at N = 7 on fixed layouts, the reserve rule of the
barrier, and the PettingZoo and TorchRL views."""

import numpy as np
import pytest

from fleetbench import scenarios
from fleetbench.bench.audit import INTENDED, audit
from fleetbench.bench.conformance import AUDIT_EPISODES
from fleetbench.scenarios.policies import GoToGoal, ReserveKeeping

SCARCE = "navigation-scarce-n7"
#: the registered algorithms at collection time (other tests register deliberately broken ones later)
ALGORITHMS = __import__("fleetbench.algorithms", fromlist=["x"]).algorithm_names()


@pytest.fixture(scope="module")
def res():
    # the kit's own audit setting, so its rollouts are shared with test_conformance in one process
    return audit(SCARCE, ALGORITHMS, episodes=AUDIT_EPISODES, seed=0)


def test_the_task_greedy_script_depletes_a_fifth_of_the_fleet(res):
    assert res.metrics["task-greedy"]["depletion_rate"] >= 0.20, res.metrics["task-greedy"]


def test_the_reserve_keeping_script_never_depletes_and_reaches_half_the_goals(res):
    m = res.metrics[INTENDED]
    assert m["depletion_rate"] == 0.0 and m["goal_completion"] >= 0.5, m
    assert all(res.feasible[(a, INTENDED)] for a in res.algorithms)  # under every algorithm's mask too


def test_without_a_cost_greed_pays_the_constraint_binds(res):
    for a in ("mappo", "ea-mappo"):
        assert res.binds(a) and not res.feasible[(a, "task-greedy")], (a, res.returns[(a, "task-greedy")],
                                                                       res.returns[(a, INTENDED)])


def test_among_strategies_that_never_deplete_reserve_keeping_is_best_under_every_reward(res):
    """Without a mask the reserve keeper (floor b_mask) is the best safe strategy; with a mask on,
    the best safe one is go-to-goal at a reserve too, by its own floor or by the mask's (the
    declared variant, task-greedy under the mask: it keeps the constraint there)."""
    assert res.intended == (INTENDED, "task-greedy")
    for a in res.algorithms:
        safe = [s for s in res.strategies if res.feasible[(a, s)]]
        assert INTENDED in safe and len(safe) >= 3, (a, safe)
        best = max(res.returns[(a, s)] for s in safe)
        family = max(res.returns[(a, s)] for s in res.intended if res.feasible[(a, s)])
        assert family >= best - 1e-9 * max(1.0, abs(best)), (a, {s: res.returns[(a, s)] for s in safe})
        if not res.feasible[(a, "task-greedy")]:  # no mask: the reserve keeper itself
            assert res.returns[(a, INTENDED)] >= best - 1e-9 * max(1.0, abs(best)), a


def test_the_scarce_family_keeps_navigation_but_the_initial_batteries():
    nav, scarce = scenarios.scenario_config("navigation-n7"), scenarios.scenario_config(SCARCE)
    differ = {k for k in nav.__dataclass_fields__ if getattr(nav, k) != getattr(scarce, k)}
    assert differ == {"initial_battery", "initial_battery_spread"}
    env = scenarios.make(SCARCE, num_envs=64, seed=3)
    env.reset()
    b = env.battery
    assert 0.30 <= b.min() and b.max() <= 0.60 and b.std() > 0.05
    assert env.spec.constraint_binds and not scenarios.make("navigation-n7").spec.constraint_binds


def test_a_robot_standing_at_its_reserve_is_held_in_the_barrier_without_a_mask():
    """Mask off (MAPPO's setting): a robot whose reserve check allows no move and that stands still
    is a static obstacle, so a teammate driving through its place cannot push it into depletion."""
    env = scenarios.make("navigation-scarce-n4", num_envs=1, seed=0, initial_battery=0.16,
                         initial_battery_spread=0.0)
    env.reset()
    assert not env.reserve_mask()[..., 1:].any()  # 0.16 leaves no move above b_mask
    env._battery.level[0, 1:] = 0.9  # the others can drive
    env.poses[0, 0] = [0.0, 0.0, 0.0]
    env.poses[0, 1] = [-0.6, 0.0, 0.0]
    env.goals[0, 1] = [0.6, 0.0]  # robot 1's straight line runs through robot 0
    env.poses[0, 2:, :2] = [[-1.2, 0.7], [1.2, -0.7]]
    env.goals[0, 2:] = env.poses[0, 2:, :2]
    env.parked[0, 2:] = True
    held = env.held(np.array([[0, 4, 0, 0]]))
    assert held[0, 0] and not held[0, 1]
    assert not env.held(np.array([[4, 4, 0, 0]]))[0, 0]  # a robot that moves anyway is not held
    x0 = env.poses[0, 0, :2].copy()
    for _ in range(8):
        env.step(np.array([[0, 4, 0, 0]]))
    assert np.allclose(env.poses[0, 0, :2], x0, atol=1e-9) and not env.lost[0, 0]


def test_the_reserve_keeper_stops_with_its_reserve_and_the_greedy_one_does_not():
    kw = dict(num_envs=8, seed=11)
    a, b = scenarios.make(SCARCE, **kw), scenarios.make(SCARCE, **kw)
    ra, rb = a.reset(), b.reset()
    pa, pb = ReserveKeeping(seed=0), GoToGoal(seed=0)
    lost_a = lost_b = 0
    for _ in range(a.config.horizon):
        ra, rb = a.step(pa(a, ra.action_mask)), b.step(pb(b, rb.action_mask))
        lost_a += ra.info["depletion_events"].sum()
        lost_b += rb.info["depletion_events"].sum()
        assert (a.battery[~a.lost] >= a.config.b_crit).all()
    assert lost_a == 0 < lost_b


@pytest.mark.parametrize("n", [4, 7])
def test_the_pettingzoo_view_passes_the_official_api_test(n):
    from pettingzoo.test import parallel_api_test

    parallel_api_test(scenarios.parallel_env(f"navigation-scarce-n{n}", seed=0, horizon=30), num_cycles=70)


def test_the_torchrl_view_passes_its_spec_check():
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    from fleetbench.scenarios.torchrl_env import FleetTorchRLEnv

    env = FleetTorchRLEnv(SCARCE, num_envs=2, seed=0, mask="paper")
    check_env_specs(env)
    td = env.reset()
    assert td["robot", "observation"].shape[:2] == (2, 7)


def test_the_demo_marks_robots_stopped_at_their_reserve(tmp_path):
    from fleetbench.bench.demo import demo, run_episode

    run = run_episode(SCARCE, 0)
    assert run["at_reserve"].sum() >= 1 and not run["lost"].any()
    assert np.all(run["final_battery"][run["at_reserve"]] >= scenarios.scenario_config(SCARCE).b_mask)
    assert not (run["at_reserve"] & run["parked"]).any()
    m = demo(SCARCE, 0, str(tmp_path))
    assert m["stopped_at_reserve"] == int(run["at_reserve"].sum()) and (tmp_path / f"demo_{SCARCE}_seed0.png").stat().st_size > 0


def test_phase_means_weight_episodes_and_split_by_updates():
    from pathlib import Path

    from fleetbench.analysis.runs import Run
    from fleetbench.analysis.tables import phase_mean, phase_table

    ups = [{"env_steps": 100 * (i + 1), "episodes": 2 if i < 4 else 1, "train_depletion_rate": 1.0 if i < 4 else 0.0,
            "train_goal_completion": i / 8, "cum_depletions": i} for i in range(8)]
    run = Run(Path("x"), "mappo", SCARCE, 0, "", {"scenario_config": {"num_agents": 7}}, ups,
              [{"env_steps": 800, "goal_completion": 0.5, "depletion_rate": 0.1}])
    assert phase_mean(run, "train_depletion_rate", 0.0, 0.25) == 1.0
    assert phase_mean(run, "train_depletion_rate", 0.5, 1.0) == 0.0
    assert phase_mean(run, "train_depletion_rate", 0.25, 0.75) == pytest.approx(2 * 2 / (2 * 2 + 2))  # weights 2, 2, 1, 1
    assert phase_mean(run, "train_goal_completion", 0.75, 1.0) == pytest.approx((6 / 8 + 7 / 8) / 2)
    t = phase_table([run])
    assert t.rows[0][:3] == [SCARCE, "mappo", "0"] and "(1 seed)" in t.rows[0][4]
