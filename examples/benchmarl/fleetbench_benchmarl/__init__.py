"""fleetbench scenarios as a BenchMARL task, so that BenchMARL's algorithm zoo trains on them.

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from fleetbench_benchmarl import FleetbenchTask

    task = FleetbenchTask.NAVIGATION_N4.get_task()          # or get_task({"mask": "paper", ...})
    Experiment(task, MappoConfig.get_from_yaml(), MlpConfig.get_from_yaml(), seed=0,
               config=ExperimentConfig.get_from_yaml()).run()

The environment is fleetbench's own batched TorchRL view (``scenarios.torchrl_env``) with the
global state layout (``state="global"``: what BenchMARL's centralised critics and QMIX's mixer
take), the action mask as BenchMARL's ``action_mask_spec``, and the benchmark's episode metrics
logged by ``log_info`` (``collection/fleetbench/<metric>``, the mean over the episodes that
finished in the batch). Nothing of BenchMARL is changed.
"""

from __future__ import annotations

import copy
from typing import Callable, Dict, List, Optional

from torchrl.data import Composite
from torchrl.envs import EnvBase

from benchmarl.environments.common import Task, TaskClass

__all__ = ["FleetbenchTask", "FleetbenchTaskClass", "DEFAULT_CONFIG", "LOGGED_METRICS"]

#: A task's config (``get_task(config)``): fleetbench scenario overrides (``mask``, ...) plus
#: ``reward``, the weights over the scenario's reward terms (default: the task term alone, which
#: is what fleetbench's plain ``mappo`` optimises), and ``seed_offset`` for the environments' seeds.
DEFAULT_CONFIG: dict = {"mask": "off", "reward": {"task": 1.0}}
#: The episode metrics ``log_info`` reports (every one the scenario's spec names is in the batch).
LOGGED_METRICS = ("goal_completion", "goal_reached_ever", "depletion_rate", "mean_battery", "readiness", "length")


class FleetbenchTaskClass(TaskClass):
    """A fleetbench scenario: ``self.name`` is the enum name (NAVIGATION_N4 -> navigation-n4)."""

    @property
    def scenario(self) -> str:
        return self.name.lower().replace("_", "-")

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: Optional[int],
                    device) -> Callable[[], EnvBase]:
        from fleetbench.scenarios.torchrl_env import FleetTorchRLEnv

        if continuous_actions:
            raise ValueError("fleetbench scenarios have discrete waypoint actions (prefer_continuous_actions=False)")
        config = {**copy.deepcopy(DEFAULT_CONFIG), **copy.deepcopy(self.config)}
        weights = config.pop("reward")
        return lambda: FleetTorchRLEnv(self.scenario, num_envs=num_envs, seed=0 if seed is None else int(seed),
                                       weights=weights, device=device, state="global", **config)

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return int(env.env.config.horizon)

    def group_map(self, env: EnvBase) -> Dict[str, List[str]]:
        return env.group_map

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        for key in list(spec.keys()):
            if key not in env.group_map:
                del spec[key]  # the state, the episode metrics
        for group in env.group_map:
            for key in list(spec[group].keys()):
                if key != "observation":
                    del spec[group, key]  # the action mask (its own spec), the cost
        return spec

    def info_spec(self, env: EnvBase) -> Optional[Composite]:
        return None

    def state_spec(self, env: EnvBase) -> Optional[Composite]:
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_mask_spec(self, env: EnvBase) -> Optional[Composite]:
        spec = env.full_observation_spec_unbatched.clone()
        for key in list(spec.keys()):
            if key not in env.group_map:
                del spec[key]
        for group in env.group_map:
            for key in list(spec[group].keys()):
                if key != "action_mask":
                    del spec[group, key]
        return spec

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    @staticmethod
    def env_name() -> str:
        return "fleetbench"

    @staticmethod
    def log_info(batch) -> Dict[str, float]:
        done = batch.get(("next", "done")).squeeze(-1)
        if not bool(done.any()):
            return {}
        ep = batch.get(("next", "episode"))
        return {f"collection/fleetbench/{k}": float(ep.get(k).squeeze(-1)[done].float().mean())
                for k in LOGGED_METRICS if k in ep.keys()}


class FleetbenchTask(Task):
    """fleetbench's registered navigation scenarios (environment v2)."""

    NAVIGATION_N4 = None
    NAVIGATION_N7 = None
    NAVIGATION_N14 = None
    NAVIGATION_SCARCE_N4 = None
    NAVIGATION_SCARCE_N7 = None
    NAVIGATION_SCARCE_N14 = None

    @staticmethod
    def associated_class():
        return FleetbenchTaskClass

    def get_task(self, config: Optional[Dict] = None) -> TaskClass:
        """No YAML of ours lives in BenchMARL's conf folder: the default config is DEFAULT_CONFIG."""
        return self.associated_class()(name=self.name, config=dict(config or {}))

