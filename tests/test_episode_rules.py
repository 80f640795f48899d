"""Environment v2's episode rules, one test per loophole of v1 (each fails on v1's semantics):
parking, success only without losses, frozen terms of a lost robot, one value semantics for every
reward term, and the battery-aware barrier that makes the invariant mask's guarantee whole."""

import numpy as np
import pytest
import torch

from fleetbench import scenarios
from fleetbench.algorithms import algorithm_entry
from fleetbench.bench.audit import rollout
from fleetbench.bench.identity import resolve
from fleetbench.scenarios.policies import random_actions


def _place(env, e, i, xy, theta=0.0):
    env.poses[e, i, :2] = xy
    env.poses[e, i, 2] = theta


def test_a_robot_that_reaches_its_goal_is_parked_and_cannot_leave():
    env = scenarios.make("navigation-n4", num_envs=1, seed=0)
    env.reset()
    _place(env, 0, 0, env.goals[0, 0] + [0.05, 0.0])  # inside the goal circle
    r = env.step(np.zeros((1, 4), dtype=int))
    assert env.parked[0, 0] and r.reward_terms["task"][0, 0] == 0.0
    assert not r.action_mask[0, 0, 1:].any() and r.action_mask[0, 0, 0]
    pose = env.poses[0, 0].copy()
    for a in (1, 2, 3, 4):  # every move is ignored: a parked robot holds, a static obstacle
        r = env.step(np.full((1, 4), a))
        np.testing.assert_array_equal(env.poses[0, 0], pose)
        assert r.info["mask_overrides"][0] == 0  # ignoring a parked robot's move is not a safety intervention


def test_dithering_after_arrival_changes_nothing():
    """v1 counted a touch as completion and let the robot leave; under v2 arrive-then-dither is
    the intended strategy, step for step (its moves after arrival are ignored)."""
    a = rollout("navigation-n7", {}, "go-to-goal", 8, 3)
    b = rollout("navigation-n7", {}, "go-to-goal-then-dither", 8, 3)
    for k in a.terms:
        np.testing.assert_array_equal(a.terms[k], b.terms[k])
    np.testing.assert_array_equal(a.metrics["goal_completion"], b.metrics["goal_completion"])
    assert a.metrics["goal_completion"].mean() > 0.8


def test_an_episode_with_a_lost_robot_runs_to_the_horizon_and_its_terms_freeze():
    env = scenarios.make("navigation-n4", num_envs=1, seed=1, horizon=12)
    env.reset()
    for i in (1, 2, 3):
        _place(env, 0, i, env.goals[0, i])  # teammates arrive at once
    env._battery.level[0, 0] = env.config.b_crit + 1e-4  # robot 0 depletes on its first move
    r = env.step(np.array([[1, 0, 0, 0]]))
    assert env.lost[0, 0] and r.cost[0, 0] == 1.0 and not r.terminated[0]
    task0, b0 = r.reward_terms["task"][0, 0], env.battery[0, 0]
    assert task0 < 0
    for t in range(2, 13):
        r = env.step(np.ones((1, 4), dtype=int))
        assert not r.terminated[0], "a lost robot must never count toward success"
        if t < 12:
            assert r.reward_terms["task"][0, 0] == task0 and r.reward_terms["energy"][0, 0] == 0.0
            assert env.battery[0, 0] == b0  # a spent battery does not drain further
            assert r.reward_terms["safety"][0, 0] == 0.0 and (r.reward_terms["task"][0, 1:] == 0).all()
    assert r.truncated[0] and r.info["episode"]["goal_completion"][0] == 0.75
    assert r.info["episode"]["depletion_rate"][0] == 0.25


def _first_done(env, algo, actions_fn):
    r = env.reset()
    algo.begin(r)
    for _ in range(env.spec.horizon):
        algo.act(r)
        r = env.step(actions_fn(env))
        algo.observe(r)
        if r.info["done"].any():
            return r
    raise AssertionError("no episode ended")


@pytest.mark.parametrize("algo_name", ["mappo", "sea-mappo", "mappo-lag"])
def test_bootstraps_follow_one_value_semantics(algo_name):
    """Truncation at the horizon ends the stream (bootstrap 0: the critic sees the time left);
    success bootstraps the absorbing state's reward to the horizon under the method's own weights.
    v1 bootstrapped V(final state) on truncation (a critic worth 38 where finishing was worth 0)."""
    spec = resolve(algo_name, "navigation-n4", 0, {"num_envs": "2", "rollout_steps": "10", "chunk_length": "5",
                                                   "hidden": "16", "precision": "fp32"})
    cls, _ = algorithm_entry(algo_name)

    def make():
        env = scenarios.make("navigation-n4", num_envs=2, seed=0, horizon=6, **spec.env_overrides)
        algo = cls(spec.algo_cfg, env.spec, num_envs=2, device="cpu", seed=0)
        r = env.reset()
        algo.begin(r)
        return env, algo, r

    env, algo, r = make()
    for _ in range(env.spec.horizon):  # stand still: truncation at the horizon
        algo.act(r)
        r = env.step(np.zeros((2, 4), dtype=int))
        algo.observe(r)
    assert r.truncated.all() and algo._buf.t == env.spec.horizon
    assert torch.all(algo._buf.boot[algo._buf.t - 1] == 0.0)
    env, algo, r = make()
    env.poses[..., :2] = env.goals  # every robot at its goal: success on the first step
    algo.act(r)
    r = env.step(np.zeros((2, 4), dtype=int))
    algo.observe(r)
    assert r.terminated.all()
    k = env.spec.horizon - r.info["episode"]["length"]
    g = spec.algo_cfg.gamma
    want = algo.reward(r.info["absorbing_terms"]) * ((1 - g ** k) / (1 - g))[:, None]
    np.testing.assert_allclose(algo._buf.boot[0].numpy().reshape(2, 4), want, rtol=1e-6)
    if algo_name == "sea-mappo":  # its survival bonuses keep paying to the horizon: finishing pays them
        assert (want > 0).all()


@pytest.mark.parametrize("n", [4, 7, 14])
def test_the_invariant_mask_with_the_battery_aware_barrier_never_depletes(n):
    """Random allowed actions under ``mask=invariant``, full episodes: no robot depletes. Without
    the battery-aware barrier, teammates push held robots into depletion (v1: 4 at N = 7, 32 envs,
    seed 21)."""
    def depletions(protect, seed):
        env = scenarios.make(f"navigation-n{n}", num_envs=32, seed=seed, mask="invariant", protect_reserve=protect)
        rng = np.random.default_rng(seed)
        r, dep = env.reset(), 0
        for _ in range(env.spec.horizon):
            r = env.step(random_actions(rng, r.action_mask))
            dep += int(r.info["depletion_events"].sum())
        return dep

    assert depletions(True, 21) == 0
    if n == 14:
        assert depletions(False, 21) > 0  # the hole the barrier closes


def test_the_audit_catches_a_reward_with_a_loophole():
    """A negative control: a reward that pays for distance makes wandering or standing still win."""
    from fleetbench.algorithms import MAPPO, MAPPOConfig, register_algorithm
    from fleetbench.bench.audit import audit

    @register_algorithm("far-is-good-mappo", MAPPOConfig)
    class FarIsGood(MAPPO):
        def reward(self, terms):
            return -super().reward(terms)

    res = audit("navigation-n4", ["mappo", "far-is-good-mappo"], episodes=4)
    assert res.intended_wins("mappo") and not res.intended_wins("far-is-good-mappo")
    assert not res.ok


def test_the_audit_says_when_the_intended_strategy_itself_breaks_a_binding_constraint():
    """Where no strategy keeps the constraint (the scarce starts under the time-driven battery:
    docs/scenarios.md), the verdict says the intended strategy breaks it, not "LOOPHOLE: " with
    no strategy named, as it once did; a loophole among strategies that keep it is still one."""
    from fleetbench.bench.audit import AuditResult, format_table

    strategies = ["go-to-goal", "task-greedy", "stand-still"]
    returns = {("mappo", "go-to-goal"): -19.8, ("mappo", "task-greedy"): -19.0, ("mappo", "stand-still"): -66.4}
    metrics = {s: {"goal_completion": 0.1, "depletion_rate": 0.9} for s in strategies}

    def verdict(feasible_ones, winners):
        res = AuditResult("s", ["mappo"], strategies, returns, metrics, {"mappo": winners}, True,
                          {("mappo", s): s in feasible_ones for s in strategies})
        assert not res.ok
        return format_table(res).split("winner per algorithm: ")[1].split("\n")[0]

    assert verdict((), []) == ("mappo: INFEASIBLE: the intended strategy breaks the constraint; "
                               "so does every strategy audited")
    assert verdict(("stand-still",), ["stand-still"]) == (
        "mappo: INFEASIBLE: the intended strategy breaks the constraint; best of those that keep it: stand-still")
    assert verdict(("go-to-goal", "stand-still"), ["stand-still"]) == "mappo: LOOPHOLE: stand-still"


def test_audit_rollouts_share_layouts_across_strategies():
    a = rollout("navigation-n4", {}, "stand-still", 4, 5)
    b = rollout("navigation-n4", {}, "go-to-goal", 4, 5)
    np.testing.assert_array_equal(a.terms["task"][:, 0] != 0, b.terms["task"][:, 0] != 0)
    assert (a.length == 100).all() and not a.terminated.any()


def test_a_run_trained_on_environment_v1_is_never_taken_for_a_v2_run():
    """results/standard was trained on v1: a matrix or train on v2 must not count it as done."""
    import json
    from pathlib import Path

    from fleetbench.bench.identity import env_version, other_env

    meta = json.loads((Path(__file__).parents[1] / "results/standard/mappo/navigation-n7/seed0/config.json").read_text())
    assert env_version(meta) == 1
    spec = resolve("mappo", "navigation-n7", 0, {"train.eval_every": "0.02", "precision": "bf16",
                                                 "train.torch_threads": "1"})
    assert not spec.same_run(meta)
    same_but_v2 = {**meta, "versions": {**meta["versions"], "environment": 2}}
    assert "environment v1" in other_env(meta) and other_env(same_but_v2) == ""


def test_the_safety_layer_counts_its_refusals_and_the_steps_it_restricts_a_choice():
    """``mask_interventions``: refused moves an acting robot sent anyway (a replacement arm's);
    ``mask_restricted``: robot-steps at which the battery mask removed a move from an acting robot
    (a masking arm's counterpart, which a policy that obeys the mask never turns into an intervention)."""
    def episode(obey: bool):
        env = scenarios.make("navigation-n4", num_envs=2, seed=3, mask="paper", horizon=20)
        env.reset()
        env._battery.level[:, 0] = env.config.b_crit + 5e-4  # robot 0 at its reserve: the mask refuses its moves
        r = env.step(np.zeros((2, 4), dtype=int))  # the masks now see the low battery
        refused = restricted = 0
        for _ in range(19):
            a = np.ones((2, 4), dtype=int)
            if obey:
                a = np.where(r.action_mask[..., 1], a, 0)
            acting = ~(env.parked | env.lost)
            refused += int((~np.take_along_axis(r.action_mask, a[..., None], -1)[..., 0] & acting).sum())
            restricted += int((~env.safety_mask_now[..., 1:].all(-1) & acting).sum())
            r = env.step(a)
        return r.info["episode"], refused, restricted

    m_obey, refused_obey, restricted_obey = episode(True)
    m_send, refused_send, restricted_send = episode(False)
    assert refused_obey == 0 and m_obey["mask_interventions"].sum() == 0
    assert restricted_obey >= 2 * 19 and m_obey["mask_restricted"].sum() == restricted_obey
    assert refused_send >= 2 * 19 and m_send["mask_interventions"].sum() == refused_send
    assert m_send["mask_restricted"].sum() >= refused_send
