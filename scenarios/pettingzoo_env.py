"""PettingZoo ``ParallelEnv`` view of one environment of a fleetbench scenario (for interop).

Agents are ``robot_0 .. robot_{N-1}``. Observations are ``{"observation", "action_mask"}`` dicts.
The scalar reward is the task term (other algorithms weight ``info[agent]["reward_terms"]``
themselves); each agent's info carries its ``cost``. All agents leave together when the episode
terminates or is truncated (robots at their goal or depleted stay in the fleet until then).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

from common import ConfigError

from .registry import make

__all__ = ["FleetParallelEnv"]


def _action(agent: str, value: Any) -> int:
    """An action as an int: integral numbers only (1.7 and "2" are errors, not 1 and 2)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer, float, np.floating)):
        raise ConfigError(f"actions: {agent}'s action must be an integer, got {value!r}")
    if not float(value).is_integer():
        raise ConfigError(f"actions: {agent}'s action must be an integer, got {value!r}")
    return int(value)


class FleetParallelEnv(ParallelEnv):
    metadata = {"name": "fleetbench", "render_modes": []}

    def __init__(self, name: str, seed: int | None = 0, **overrides: Any):
        self._seed = 0 if seed is None else seed
        self._env = make(name, num_envs=1, seed=self._seed, **overrides)
        self._env.config.validate()
        n = self._env.num_agents
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.metadata = {"name": name, "render_modes": []}
        self._result = None
        # Declared bounds, field by field of the spec: the barrier keeps every robot inside the
        # arena, batteries are in [0, 1]; fields this view does not know are unbounded.
        x_min, x_max, y_min, y_max = self._env.fleet.c.arena
        w, hgt = x_max - x_min, y_max - y_min
        known = {"pose": ([x_min, y_min, -np.pi], [x_max, y_max, np.pi]), "goal_offset": ([-w, -hgt], [w, hgt])}
        spec = self._env.spec
        low, high = [], []
        for name, width in spec.obs_fields:
            lo, hi = known.get(name, ([0.0] * width, [1.0] * width) if name in ("battery", "fleet_battery")
                               else ([-np.inf] * width, [np.inf] * width))
            low += lo
            high += hi
        self._obs_space = spaces.Dict({
            "observation": spaces.Box(np.array(low, dtype=np.float32), np.array(high, dtype=np.float32), dtype=np.float32),
            "action_mask": spaces.Box(0, 1, shape=(spec.num_actions,), dtype=np.int8),
        })
        self._act_space = spaces.Discrete(spec.num_actions)

    @property
    def env(self):
        """The underlying batched environment (E = 1)."""
        return self._env

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Space:
        return self._act_space

    def _obs(self, result) -> dict[str, dict[str, np.ndarray]]:
        mask = result.action_mask[0].astype(np.int8)
        return {a: {"observation": result.obs[0, i].copy(), "action_mask": mask[i].copy()}
                for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        result = self._env.reset(seed=[seed] if seed is not None else None)
        self.agents = list(self.possible_agents)
        self._result = result
        infos = {a: {"cost": 0.0} for a in self.agents}
        return self._obs(result), infos

    def step(self, actions: dict[str, int]):
        if not self.agents:
            raise RuntimeError("step() called after the episode ended; call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions: missing an action for {missing[0]} (all {len(self.agents)} agents act every step)")
        unknown = [a for a in actions if a not in self.possible_agents]
        if unknown:
            raise ConfigError(f"actions: unknown agent {unknown[0]!r}; agents are robot_0 .. robot_{len(self.possible_agents) - 1}")
        act = np.array([[_action(a, actions[a]) for a in self.possible_agents]])
        result = self._env.step(act)
        done = bool(result.terminated[0] or result.truncated[0])
        # On the last step report the finished episode's observation, not the autoreset one.
        obs_src = result
        if done:
            obs_src = type(result)(result.info["final_obs"], result.info["final_state"], result.action_mask,
                                   result.reward_terms, result.cost, result.terminated, result.truncated, {})
        obs = self._obs(obs_src)
        rew = {a: float(result.reward_terms["task"][0, i]) for i, a in enumerate(self.possible_agents)}
        term = {a: bool(result.terminated[0]) for a in self.possible_agents}
        trunc = {a: bool(result.truncated[0]) for a in self.possible_agents}
        infos = {a: {"cost": float(result.cost[0, i]),
                     "reward_terms": {k: float(v[0, i]) for k, v in result.reward_terms.items()}}
                 for i, a in enumerate(self.possible_agents)}
        if done:
            self.agents = []
        self._result = result
        return obs, rew, term, trunc, infos

    def state(self) -> np.ndarray:
        return self._result.state[0, 0].copy() if self._result is not None else None

    def close(self) -> None:
        pass
