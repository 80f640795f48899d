"""fleetbench scenarios: the batched, CBF-filtered Robotarium fleet simulator and its tasks.

    env = scenarios.make("navigation-n7", num_envs=16, seed=0)
    result = env.reset()
    result = env.step(actions)          # actions: int array [E, N]
"""

from . import cbf  # noqa: F401  (scenarios.cbf.solve_barrier_qp is public)
from .navigation import ACTIONS, NUM_ACTIONS, NavigationConfig, NavigationEnv, StepResult
from .registry import ConfigError, make, register_scenario, scenario_config, scenario_names
from . import scarce  # noqa: F401,E402  (registers the navigation-scarce-n* family)

__all__ = ["make", "register_scenario", "scenario_names", "scenario_config", "ConfigError", "StepResult",
           "NavigationConfig", "NavigationEnv", "ACTIONS", "NUM_ACTIONS", "cbf", "parallel_env"]


def parallel_env(name: str, seed: int | None = 0, **overrides):
    """PettingZoo ParallelEnv view of one environment of scenario ``name``."""
    from .pettingzoo_env import FleetParallelEnv

    return FleetParallelEnv(name, seed=seed, **overrides)
