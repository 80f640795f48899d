"""fleetbench scenarios: the batched, CBF-filtered Robotarium fleet simulator and its tasks.

    from fleetbench import scenarios
    env = scenarios.make("navigation-n7", num_envs=16, seed=0)
    result = env.reset()
    result = env.step(actions)          # actions: int array [E, N]
"""

from . import cbf  # noqa: F401  (scenarios.cbf.solve_barrier_qp is public)
from .actions import ACTIONS, NUM_ACTIONS
from .base import Scenario, ScenarioSpec, StepResult, spaced_points
from .navigation import NavigationConfig, NavigationEnv
from .registry import (ConfigError, make, register_family, register_scenario, scenario_config, scenario_env_version,
                       scenario_names)
from . import scarce  # noqa: F401,E402  (registers the navigation-scarce-n* family)

__all__ = ["make", "register_scenario", "register_family", "scenario_names", "scenario_config", "scenario_env_version",
           "ConfigError", "Scenario", "ScenarioSpec", "StepResult", "spaced_points", "NavigationConfig", "NavigationEnv",
           "ACTIONS", "NUM_ACTIONS", "cbf", "parallel_env"]


def parallel_env(name: str, seed: int | None = 0, **overrides):
    """PettingZoo ParallelEnv view of one environment of scenario ``name``."""
    from .pettingzoo_env import FleetParallelEnv

    return FleetParallelEnv(name, seed=seed, **overrides)
