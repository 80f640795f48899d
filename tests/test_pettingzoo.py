"""The PettingZoo ParallelEnv view: the official API test plus our containment and seed checks."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from fleetbench import scenarios
SIZES = [4, 7, 14]


@pytest.mark.parametrize("n", SIZES)
def test_parallel_api_test(n):
    parallel_api_test(scenarios.parallel_env(f"navigation-n{n}", seed=0, horizon=30), num_cycles=70)


def _episode(env, seed, action_seed):
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    trace = [obs]
    while env.agents:
        actions = {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(actions)
        trace.append((obs, rew, term, trunc, {a: i["cost"] for a, i in infos.items()}))
    return trace


@pytest.mark.parametrize("n", SIZES)
def test_every_observation_lies_in_its_space(n):
    env = scenarios.parallel_env(f"navigation-n{n}", seed=1, horizon=40)
    for item in _episode(env, seed=1, action_seed=1):
        obs = item if isinstance(item, dict) else item[0]
        for agent, o in obs.items():
            assert env.observation_space(agent).contains(o), (agent, o)


@pytest.mark.parametrize("n", SIZES)
def test_two_instances_with_the_same_seed_agree_over_a_whole_episode(n):
    a = _episode(scenarios.parallel_env(f"navigation-n{n}", seed=5, horizon=40), seed=5, action_seed=9)
    b = _episode(scenarios.parallel_env(f"navigation-n{n}", seed=5, horizon=40), seed=5, action_seed=9)
    assert len(a) == len(b) > 1
    for x, y in zip(a, b):
        xs, ys = (x, y) if isinstance(x, dict) else (x[0], y[0])
        for agent in xs:
            np.testing.assert_array_equal(xs[agent]["observation"], ys[agent]["observation"])
        if not isinstance(x, dict):
            assert x[1:] == y[1:]
    c = _episode(scenarios.parallel_env(f"navigation-n{n}", seed=6, horizon=40), seed=6, action_seed=9)
    assert not np.array_equal(a[0]["robot_0"]["observation"], c[0]["robot_0"]["observation"])


@pytest.mark.parametrize("bad,needle", [({"robot_9": 0}, "unknown agent"), ({"robot_0": 1.7}, "must be an integer"),
                                        ({"robot_0": "2"}, "must be an integer"), ({"robot_0": True}, "must be an integer")])
def test_bad_actions_get_one_line_errors(bad, needle):
    from fleetbench.common import ConfigError

    env = scenarios.parallel_env("navigation-n4", seed=0)
    env.reset(seed=0)
    actions = {a: 0 for a in env.agents}
    actions.update(bad)
    with pytest.raises(ConfigError, match=needle) as exc:
        env.step(actions)
    assert "\n" not in str(exc.value)
    obs, *_ = env.step({a: 2.0 for a in env.agents})  # integral floats are fine
    assert set(obs) == set(env.possible_agents)
