"""PettingZoo ``ParallelEnv`` view of one environment of a fleetbench scenario (for interop).

Agents are ``robot_0 .. robot_{N-1}``. Observations are ``{"observation", "action_mask"}`` dicts;
on an episode's last step both belong to the finished episode. The scalar reward is the task
term; other algorithms weight the unweighted terms in ``info[agent]["reward_<term>"]``
themselves. Infos are flat floats with the same keys at ``reset`` and ``step`` (``cost``, one
``reward_<term>`` per reward term and one ``episode_<metric>`` per metric of the scenario spec), so
TorchRL and SuperSuit can stack them. The ``episode_*`` values are the fleet's episode metrics
(goal completion, depletion rate, mean battery, ...) at an episode's last step and NaN before it,
and the next ``reset`` repeats them (NaN if no episode ended before it): an autoresetting wrapper
that merges the reset's infos over the last step's (SuperSuit) keeps them. What Gymnasium's
RecordEpisodeStatistics reports, kept flat; SB3 users collect them with
``VecMonitor(venv, info_keywords=("episode_goal_completion", ...))`` (``scenarios.adapters``). ``state()`` is the
global state (the fleet-wide fields of the scenario's critic state: every ``fleet_*`` field and
``time_left``), described by ``state_space``. ``action_masks()`` gives the [N, actions] mask in
agent order (what sb3-contrib's MaskablePPO asks for; ``scenarios.adapters.sb3_action_masks``
exposes it through SuperSuit's vector env). ``render_mode``: None, ``"rgb_array"`` (``render()``
returns an [H, W, 3] uint8 frame, ``scenarios.render``) or ``"human"`` (the same frame in a
matplotlib window). All agents leave together when the episode terminates or is truncated
(robots at their goal or depleted stay in the fleet until then).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

from fleetbench.common import ConfigError

from .registry import make

__all__ = ["FleetParallelEnv"]


def _action(agent: str, value: Any) -> int:
    """An action as an int: integral numbers only (1.7 and "2" are errors, not 1 and 2)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer, float, np.floating)):
        raise ConfigError(f"actions: {agent}'s action must be an integer, got {value!r}")
    if not float(value).is_integer():
        raise ConfigError(f"actions: {agent}'s action must be an integer, got {value!r}")
    return int(value)


RENDER_MODES = ("human", "rgb_array")


class FleetParallelEnv(ParallelEnv):
    metadata = {"name": "fleetbench", "render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(self, name: str, seed: int | None = 0, render_mode: str | None = None, **overrides: Any):
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ConfigError(f"render_mode: must be None, 'human' or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._seed = 0 if seed is None else seed
        self._env = make(name, num_envs=1, seed=self._seed, **overrides)
        self._env.config.validate()
        n = self._env.num_agents
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.metadata = {"name": name, "render_modes": list(RENDER_MODES), "render_fps": 10}
        self._result = None
        self._ended = None  # the metrics of the episode that ended at the last step (its reset repeats them)
        self._mask = None  # [N, A] int8: the mask that belongs to the observation last returned
        self._figure = None
        self._final_frame = None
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
        # the global state: the fleet-wide fields of the agent-specific critic state
        own = {f for f, _ in spec.state_fields if not (f.startswith("fleet_") or f == "time_left")}
        self._state_cols = spec.columns("state", drop=tuple(own))
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(len(self._state_cols),), dtype=np.float32)
        self._info_keys = (("cost",) + tuple(f"reward_{t}" for t in spec.reward_terms)
                           + tuple(f"episode_{m}" for m in spec.episode_metrics))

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

    def _obs(self, obs: np.ndarray, mask: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        self._mask = mask.astype(np.int8)
        return {a: {"observation": obs[i].copy(), "action_mask": self._mask[i].copy()}
                for i, a in enumerate(self.possible_agents)}

    def _infos(self, cost: np.ndarray, terms: dict, episode: dict | None = None) -> dict[str, dict[str, float]]:
        """``episode``: the finished episode's metrics (floats), else NaN."""
        ep = {f"episode_{m}": episode[m] if episode is not None else float("nan")
              for m in self._env.spec.episode_metrics}
        return {a: {"cost": float(cost[i]), **{f"reward_{k}": float(terms[k][i]) for k in self._env.spec.reward_terms},
                    **ep} for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        result = self._env.reset(seed=[seed] if seed is not None else None)
        self.agents = list(self.possible_agents)
        self._result, self._state, self._final_frame = result, result.state[0, 0], None
        n = len(self.possible_agents)
        zeros = np.zeros(n)
        obs = self._obs(result.obs[0], result.action_mask[0])
        if self.render_mode == "human":
            self.render()
        ended, self._ended = self._ended, None
        return obs, self._infos(zeros, {k: zeros for k in self._env.spec.reward_terms}, ended)

    def step(self, actions: dict[str, int]):
        if self._result is None:
            raise RuntimeError("step() called before reset(); call reset() first")
        if not self.agents:
            raise RuntimeError("step() called after the episode ended; call reset()")
        if not isinstance(actions, dict):
            raise ConfigError(f"actions: must be a dict of agent name -> action, got {type(actions).__name__}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions: missing an action for {missing[0]} (all {len(self.agents)} agents act every step)")
        unknown = [a for a in actions if a not in self.possible_agents]
        if unknown:
            raise ConfigError(f"actions: unknown agent {unknown[0]!r}; agents are robot_0 .. robot_{len(self.possible_agents) - 1}")
        act = np.array([[_action(a, actions[a]) for a in self.possible_agents]])
        env = self._env
        goals, lost = env.goals[0].copy(), env.lost[0].copy()  # the episode's, for its last frame
        result = env.step(act)
        done = bool(result.terminated[0] or result.truncated[0])
        # On the last step the observation, its mask and the state are the finished episode's,
        # not the autoreset one's.
        if done:
            info = result.info
            mask = info.get("final_action_mask", np.ones_like(result.action_mask))[0]
            obs = self._obs(info["final_obs"][0], mask)
            self._state = info["final_state"][0, 0]
            if "final_poses" in info:
                b = info["final_battery"][0]
                self._final_frame = (info["final_poses"][0], goals, b, lost | (b < env.config.b_crit))
        else:
            obs = self._obs(result.obs[0], result.action_mask[0])
            self._state = result.state[0, 0]
        rew = {a: float(result.reward_terms["task"][0, i]) for i, a in enumerate(self.possible_agents)}
        term = {a: bool(result.terminated[0]) for a in self.possible_agents}
        trunc = {a: bool(result.truncated[0]) for a in self.possible_agents}
        self._ended = {m: float(v[0]) for m, v in result.info["episode"].items()} if done else None
        infos = self._infos(result.cost[0], {k: v[0] for k, v in result.reward_terms.items()}, self._ended)
        if done:
            self.agents = []
        self._result = result
        if self.render_mode == "human":
            self.render()
        return obs, rew, term, trunc, infos

    def state(self) -> np.ndarray:
        """The global state [fleet-wide fields] of the observation last returned."""
        if self._result is None:
            raise RuntimeError("state() called before reset()")
        return self._state[self._state_cols].astype(np.float32)

    def action_masks(self) -> np.ndarray:
        """[N, actions] bool: the mask of the observation last returned, in agent order."""
        if self._mask is None:
            raise RuntimeError("action_masks() called before reset()")
        return self._mask.astype(bool)

    def render(self):
        """An [H, W, 3] uint8 frame (``rgb_array``), or the frame shown in a window (``human``)."""
        if self.render_mode is None:
            return None
        if self._result is None:
            raise RuntimeError("render() called before reset()")
        from .render import rgb_frame

        env = self._env
        if not self.agents and self._final_frame is not None:  # the finished episode's last state
            poses, goals, battery, lost = self._final_frame
        else:
            poses, goals, battery, lost = env.poses[0], env.goals[0], env.battery[0], env.lost[0]
        c = env.config
        frame = rgb_frame(poses, goals, battery, lost, env.fleet.c.arena, c.b_crit, c.b_mask)
        if self.render_mode == "rgb_array":
            return frame
        import matplotlib.pyplot as plt

        if self._figure is None:
            plt.ion()
            self._figure = plt.subplots(figsize=(6.4, 4.8))
            self._figure[1].set_axis_off()
            self._image = self._figure[1].imshow(frame)
        else:
            self._image.set_data(frame)
        self._figure[0].canvas.draw_idle()
        plt.pause(0.001)
        return None

    def close(self) -> None:
        if self._figure is not None:
            import matplotlib.pyplot as plt

            plt.close(self._figure[0])
            self._figure = None
