"""Real external clients of the PettingZoo view, run unchanged (the ``test`` extra): SuperSuit's
vectorisation with Stable-Baselines3 PPO, sb3-contrib's MaskablePPO using the mask (through the
``scenarios.adapters.sb3_action_masks`` adapter), and TorchRL's ``PettingZooWrapper`` with the
mask and the global state."""

import json

import numpy as np
import pytest
import torch

from fleetbench import scenarios
supersuit = pytest.importorskip("supersuit")
pytest.importorskip("stable_baselines3")


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _sb3_vec(mask="paper", copies=2):
    venv = supersuit.pettingzoo_env_to_vec_env_v1(scenarios.parallel_env("navigation-n4", mask=mask))
    return supersuit.concat_vec_envs_v1(venv, copies, num_cpus=0, base_class="stable_baselines3")


def test_supersuit_and_sb3_ppo_train_a_few_thousand_steps():
    from stable_baselines3 import PPO

    venv = _sb3_vec()
    assert venv.num_envs == 8  # 2 copies x 4 robots
    model = PPO("MultiInputPolicy", venv, n_steps=256, batch_size=256, n_epochs=2, verbose=0)  # no seed: SuperSuit's ConcatVecEnv has no seed()
    model.learn(3072)
    assert model.num_timesteps >= 3072
    assert all(np.isfinite(p.detach().numpy()).all() for p in model.policy.parameters())


def test_sb3_reads_the_benchmarks_episode_metrics_from_the_views_infos():
    """The headline numbers reach an SB3 user: VecMonitor(info_keywords=...) over SuperSuit's vector
    env puts each finished episode's metrics in ep_info_buffer (NaN never: they are read at done)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from fleetbench.scenarios.adapters import episode_info_keys

    keys = episode_info_keys(scenarios.parallel_env("navigation-n4"))
    assert {"episode_goal_completion", "episode_depletion_rate", "episode_mean_battery"} <= set(keys)
    venv = VecMonitor(_sb3_vec(), info_keywords=keys)
    model = PPO("MultiInputPolicy", venv, n_steps=128, batch_size=256, n_epochs=1, verbose=0)
    model.learn(2048)  # 256 steps per copy: at least two episodes of the 100-step horizon
    assert len(model.ep_info_buffer) >= 8
    for ep in model.ep_info_buffer:
        assert 0.0 <= ep["episode_goal_completion"] <= 1.0 and 0.0 <= ep["episode_depletion_rate"] <= 1.0
        assert 0.0 <= ep["episode_mean_battery"] <= 1.0 and ep["l"] <= 100


def test_maskable_ppo_never_takes_a_masked_action():
    sb3_contrib = pytest.importorskip("sb3_contrib")
    from fleetbench.scenarios.adapters import sb3_action_masks

    venv = sb3_action_masks(_sb3_vec(mask="invariant"))
    model = sb3_contrib.MaskablePPO("MultiInputPolicy", venv, n_steps=256, batch_size=256, n_epochs=1, verbose=0)
    model.learn(2048)
    assert model.num_timesteps >= 2048
    # the masks the adapter serves are the observations' own, and the policy respects them
    obs = venv.reset()
    for _ in range(150):
        masks = np.stack(venv.env_method("action_masks"))
        np.testing.assert_array_equal(masks, obs["action_mask"].astype(bool))
        act, _ = model.predict(obs, action_masks=masks, deterministic=False)
        assert masks[np.arange(len(act)), act].all()
        obs, *_ = venv.step(act)


def test_torchrl_pettingzoo_wrapper_collects_with_mask_and_state():
    pytest.importorskip("torchrl")
    from torchrl.envs import PettingZooWrapper

    env = PettingZooWrapper(scenarios.parallel_env("navigation-n4", mask="paper"), use_mask=True, return_state=True)
    td = env.rollout(300, break_when_any_done=False)
    assert td.batch_size == torch.Size([300])
    assert td["robot", "action_mask"].shape == (300, 4, 5)
    assert td["state"].shape == (300, env.state_space.shape[0])
    acts, masks = td["robot", "action"], td["robot", "action_mask"]
    assert masks.gather(-1, acts.unsqueeze(-1)).all()  # random actions drawn from the mask
    assert set(td["next", "robot", "info"].keys()) >= {"cost", "reward_task", "reward_energy"}


def test_view_contract_for_clients():
    """render_mode, flat JSON-able infos with the same keys at reset and step, a global state with
    its space, and the mask of the observation it comes with (also on the last step)."""
    env = scenarios.parallel_env("navigation-n4", mask="paper", render_mode="rgb_array")
    obs, info = env.reset(seed=3)
    keys = {a: set(v) for a, v in info.items()}
    assert env.state().shape == env.state_space.shape and env.state_space.contains(env.state())
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3 and frame.std() > 0
    for _ in range(200):
        obs, rew, term, trunc, info = env.step({a: 4 for a in env.agents})  # all drive right
        json.dumps(info)
        assert {a: set(v) for a, v in info.items()} == keys
        finished = not env.agents
        assert all(np.isfinite(v["episode_goal_completion"]) == finished for v in info.values())
        np.testing.assert_array_equal(env.action_masks(), np.stack([obs[a]["action_mask"] for a in env.possible_agents]).astype(bool))
        if not env.agents:
            break
    assert not env.agents  # truncated at the horizon
    # the last observation and its mask are the finished episode's: the batteries are spent
    b = np.array([obs[a]["observation"][5] for a in env.possible_agents])
    assert (b < 0.9).all()
    assert env.render().shape == frame.shape
    with pytest.raises(scenarios.ConfigError, match="render_mode"):
        scenarios.parallel_env("navigation-n4", render_mode="video")


def test_torchrl_batched_view_passes_check_env_specs_and_collects():
    """The EnvBase over all E environments: TorchRL's own spec check, then a collector batch in
    which every random action respects the mask and finished episodes report their done flags."""
    pytest.importorskip("torchrl")
    from tensordict.nn import TensorDictModule
    from torchrl.collectors import Collector
    from torchrl.envs.utils import check_env_specs

    from fleetbench.scenarios.torchrl_env import FleetTorchRLEnv

    env = FleetTorchRLEnv("navigation-n4", num_envs=4, seed=0, mask="paper")
    check_env_specs(env)
    assert env.group_map == {"robot": ["robot_0", "robot_1", "robot_2", "robot_3"]}

    class Random(torch.nn.Module):
        def forward(self, mask):
            return torch.distributions.Categorical(logits=torch.where(mask, 0.0, -1e9)).sample()

    policy = TensorDictModule(Random(), in_keys=[("robot", "action_mask")], out_keys=[("robot", "action")])
    collector = Collector(env, policy, frames_per_batch=4 * 150, total_frames=4 * 150)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.batch_size == torch.Size([4, 150])
    acts, masks = batch["robot", "action"], batch["robot", "action_mask"]
    assert masks.gather(-1, acts.unsqueeze(-1)).all()
    assert batch["next", "done"].sum() >= 4  # every env finished at least once (the horizon is 100)
    assert batch["next", "robot", "reward"].shape == (4, 150, 4, 1)
    # the benchmark's own episode metrics, valid where done (the same numbers the simulator reported)
    done = batch["next", "done"].squeeze(-1)
    gc = batch["next", "episode", "goal_completion"].squeeze(-1)
    length = batch["next", "episode", "length"].squeeze(-1)
    assert (length[done] >= 1).all() and (length[~done] == 0).all() and ((gc >= 0) & (gc <= 1)).all()
    assert set(env.metric_names) >= {"goal_completion", "depletion_rate", "mean_battery"}


@pytest.mark.parametrize("scenario", ["navigation-n4", "navigation-scarce-n7", "formation-n4"])
def test_torchrl_global_state_is_the_agent_independent_part_of_the_state(scenario):
    """state="global": [E, G] without an agent dimension (BenchMARL's state_spec, a QMIX mixer);
    its columns are the same for every robot in the agent-specific state, checked on a rollout."""
    pytest.importorskip("torchrl")
    if scenario.startswith("formation"):
        pytest.importorskip("fleetbench_formation")
    from torchrl.envs.utils import check_env_specs

    from fleetbench import scenarios
    from fleetbench.scenarios.policies import random_actions
    from fleetbench.scenarios.torchrl_env import FleetTorchRLEnv, global_state_columns

    env = FleetTorchRLEnv(scenario, num_envs=3, seed=1, state="global")
    check_env_specs(env)
    sim = scenarios.make(scenario, num_envs=3, seed=1)
    cols = global_state_columns(sim.spec)
    n = sim.num_agents
    assert env.observation_spec["state"].shape == (3, len(cols)) and len(cols) > 7 * n
    r, rng = sim.reset(), np.random.default_rng(0)
    for _ in range(30):
        g = r.state[:, :, cols]
        assert np.array_equal(g, np.broadcast_to(g[:, :1], g.shape))
        r = sim.step(random_actions(rng, r.action_mask))


def test_torchrl_mappo_example_trains_a_few_iterations():
    pytest.importorskip("torchrl")
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "torchrl_mappo.py"
    spec = importlib.util.spec_from_file_location("torchrl_mappo", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(["--iterations", "2", "--envs", "4"])
    assert len(out["history"]) == 2 and all(np.isfinite(h["loss"]) for h in out["history"])
