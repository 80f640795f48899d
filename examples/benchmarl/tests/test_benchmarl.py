"""The BenchMARL example in its own virtual environment (examples/benchmarl/setup_venv.sh): the
TorchRL view under BenchMARL's torchrl, and BenchMARL's MAPPO and QMIX training on navigation-n4
unchanged, with the benchmark's goal completion and depletion logged."""

import json

import pytest
import torch

benchmarl = pytest.importorskip("benchmarl")


def test_the_venv_has_benchmarls_pins_not_fleetbenchs():
    import torchrl

    assert benchmarl.__version__ == "1.5.2" and torchrl.__version__.startswith("0.11.")


def test_the_task_exposes_global_state_mask_and_observation_specs():
    from torchrl.envs.utils import check_env_specs

    from fleetbench_benchmarl import FleetbenchTask

    task = FleetbenchTask.NAVIGATION_N4.get_task()
    env = task.get_env_fun(num_envs=3, continuous_actions=False, seed=0, device="cpu")()
    check_env_specs(env)
    assert task.group_map(env) == {"robot": [f"robot_{i}" for i in range(4)]}
    assert list(task.state_spec(env).keys()) == ["state"] and task.state_spec(env)["state"].shape == (33,)  # N = 4: batteries 4, poses 12, goals 8, velocities 8, time 1
    assert list(task.action_mask_spec(env)["robot"].keys()) == ["action_mask"]
    assert list(task.observation_spec(env)["robot"].keys()) == ["observation"]


@pytest.mark.parametrize("algorithm,extra", [
    ("mappo", ["on_policy_n_minibatch_iters=2"]),
    ("qmix", ["off_policy_n_optimizer_steps=4", "off_policy_train_batch_size=32"]),
])
def test_benchmarl_trains_on_navigation_and_logs_the_benchmarks_metrics(tmp_path, algorithm, extra):
    from fleetbench_benchmarl.run import main

    torch.manual_seed(0)
    exp = [f"--exp={e}" for e in extra]
    res = main(["--algorithm", algorithm, "--task", "navigation-n4", "--frames", "800", "--envs", "8",
                "--eval-episodes", "8", "--out", str(tmp_path), *exp])
    assert res["frames"] == 800
    log = res["collection_log"]  # BenchMARL's own CSV logger wrote our metrics
    for k in ("goal_completion", "depletion_rate", "mean_battery"):
        assert 0.0 <= log[f"collection_fleetbench_{k}"] <= 1.0, log
    g = res["greedy"]
    assert 0.0 <= g["goal_completion"] <= g["goal_reached_ever"] <= 1.0 and 0.0 <= g["depletion_rate"] <= 1.0
    assert json.loads((tmp_path / "result.json").read_text())["greedy"] == g
