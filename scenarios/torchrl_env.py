"""A TorchRL ``EnvBase`` over the whole batched simulator (all E environments in one call), so that
TorchRL / BenchMARL algorithms train on fleetbench scenarios without the E = 1 PettingZoo view.

Layout (TorchRL's multi-agent convention, one group ``"robot"`` of N agents; ``group_map``):

- ``("robot", "observation")`` [E, N, obs], ``("robot", "action_mask")`` [E, N, A] bool,
  ``"state"`` and ``("robot", "action")`` [E, N] (categorical). ``state="agent"`` (default):
  ``"state"`` [E, N, state], the agent-specific critic state; ``state="global"``: [E, G], the
  agent-independent fields of it (those named ``fleet_*`` and ``time_left``: every robot's pose,
  goal offset, velocity and battery, and the time left), the layout a centralised critic without
  an agent dimension expects (BenchMARL's ``state_spec``, QMIX's mixer);
- ``("robot", "reward")`` [E, N, 1]: the task term, or ``weights`` over the reward terms;
  ``("robot", "cost")`` [E, N, 1];
- ``done`` / ``terminated`` / ``truncated`` [E, 1], repeated per agent under ``"robot"``;
- ``("episode", metric)`` [E, 1] float32 for every name of ``spec.episode_metrics`` (goal
  completion as environment v2 defines it, depletion rate, final battery, ...): the finished
  episode's value where ``done``, 0 elsewhere, so a TorchRL or BenchMARL logger can report the
  benchmark's own metrics (``done`` selects the valid entries).

The simulator resets a finished environment inside its own step; this view returns the finished
episode's last observation in ``next`` (as TorchRL expects) and hands out the new episode's first
one at the partial ``reset`` TorchRL then asks for. Requires ``torchrl`` (the ``interop`` extra).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import Binary, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .registry import make

__all__ = ["FleetTorchRLEnv", "global_state_columns"]


def global_state_columns(spec) -> np.ndarray:
    """The state columns that are the same for every agent: fields named ``fleet_*`` and
    ``time_left`` (the scenario contract's naming; tests check the property on rollouts)."""
    keep = tuple(f for f, _ in spec.state_fields if f.startswith("fleet_") or f == "time_left")
    return spec.columns("state", drop=tuple(f for f, _ in spec.state_fields if f not in keep))


class FleetTorchRLEnv(EnvBase):
    def __init__(self, name: str, num_envs: int = 16, seed: int = 0, weights: dict[str, float] | None = None,
                 device: str = "cpu", state: str = "agent", **overrides):
        self._env = make(name, num_envs=num_envs, seed=seed, **overrides)
        spec = self._env.spec
        e, n, a = num_envs, spec.num_agents, spec.num_actions
        super().__init__(device=device, batch_size=torch.Size([e]))
        self.weights = dict(weights or {"task": 1.0})
        unknown = set(self.weights) - set(spec.reward_terms)
        if unknown:
            from fleetbench.common import ConfigError

            raise ConfigError(f"weights: unknown reward terms {sorted(unknown)}; the scenario has {list(spec.reward_terms)}")
        bad = sorted(k for k, w in self.weights.items() if isinstance(w, bool) or not isinstance(w, (int, float))
                     or not math.isfinite(w))
        if bad:
            from fleetbench.common import ConfigError

            raise ConfigError(f"weights.{bad[0]}: must be a finite number, got {self.weights[bad[0]]!r}")
        if state not in ("agent", "global"):
            from fleetbench.common import ConfigError

            raise ConfigError(f"state: must be 'agent' or 'global', got {state!r}")
        self.state_layout = state
        self._global_cols = global_state_columns(spec)
        self.group_map = {"robot": [f"robot_{i}" for i in range(n)]}
        obs_dim, state_dim = len(spec.columns("obs")), len(spec.columns("state"))
        self.metric_names = tuple(spec.episode_metrics)
        state_spec = (Unbounded(shape=(e, n, state_dim)) if state == "agent"
                      else Unbounded(shape=(e, len(self._global_cols))))
        self.observation_spec = Composite(
            robot=Composite(observation=Unbounded(shape=(e, n, obs_dim)), action_mask=Binary(n=a, shape=(e, n, a), dtype=torch.bool),
                            cost=Unbounded(shape=(e, n, 1)), shape=(e, n)),
            state=state_spec,
            episode=Composite({k: Unbounded(shape=(e, 1)) for k in self.metric_names}, shape=(e,)), shape=(e,))
        self.action_spec = Composite(robot=Composite(action=Categorical(n=a, shape=(e, n)), shape=(e, n)), shape=(e,))
        self.reward_spec = Composite(robot=Composite(reward=Unbounded(shape=(e, n, 1)), shape=(e, n)), shape=(e,))
        self.done_spec = Composite(
            done=Categorical(2, shape=(e, 1), dtype=torch.bool), terminated=Categorical(2, shape=(e, 1), dtype=torch.bool),
            truncated=Categorical(2, shape=(e, 1), dtype=torch.bool),
            robot=Composite(done=Categorical(2, shape=(e, n, 1), dtype=torch.bool),
                            terminated=Categorical(2, shape=(e, n, 1), dtype=torch.bool),
                            truncated=Categorical(2, shape=(e, n, 1), dtype=torch.bool), shape=(e, n)),
            shape=(e,))
        self._result = None
        self._pending = np.zeros(e, dtype=bool)  # finished, its next episode already started inside the simulator

    @property
    def env(self):
        """The underlying batched simulator."""
        return self._env

    def _obs_td(self, obs, mask, state, episode: dict | None = None) -> TensorDict:
        e, n = self.batch_size[0], self._env.num_agents
        t = lambda x, dt=torch.float32: torch.as_tensor(np.ascontiguousarray(x), dtype=dt, device=self.device)  # noqa: E731
        if self.state_layout == "global":
            state = state[:, 0, self._global_cols]  # the same for every robot
        ep = {}
        for k in self.metric_names:
            v = np.zeros(e, dtype=np.float32)
            if episode is not None and k in episode:
                valid = np.asarray(episode["done"], dtype=bool)
                v[valid] = np.asarray(episode[k], dtype=np.float32)[valid]
            ep[k] = t(v[:, None])
        return TensorDict({"robot": TensorDict({"observation": t(obs), "action_mask": t(mask, torch.bool)}, [e, n]),
                           "state": t(state), "episode": TensorDict(ep, [e])}, [e], device=self.device)

    def _reset(self, tensordict: TensorDict | None = None, **kwargs) -> TensorDict:
        which = None if tensordict is None else tensordict.get("_reset", None)
        if self._result is None or which is None or bool(which.all()):
            if self._result is None or which is None or not self._pending.all():
                self._result = self._env.reset()
            self._pending[:] = False
        else:
            idx = which.reshape(-1).cpu().numpy()
            if (idx & ~self._pending).any():
                raise RuntimeError("a partial reset of an unfinished environment (the simulator resets "
                                   "environments when they finish)")
            self._pending[idx] = False
        r = self._result
        e, n = self.batch_size[0], self._env.num_agents
        out = self._obs_td(r.obs, r.action_mask, r.state)
        out["robot"].set("cost", torch.zeros(e, n, 1, device=self.device))
        z = torch.zeros(e, 1, dtype=torch.bool, device=self.device)
        out.update({"done": z, "terminated": z.clone(), "truncated": z.clone()})
        out["robot"].update({k: torch.zeros(e, n, 1, dtype=torch.bool, device=self.device)
                             for k in ("done", "terminated", "truncated")})
        return out

    def _step(self, tensordict: TensorDict) -> TensorDict:
        act = tensordict["robot", "action"]
        if act.ndim == 3:  # one-hot: exactly one 1 per robot (argmax would make NaN or all-zero rows action 0)
            if act.shape[-1] != self._env.spec.num_actions or not (((act == 0) | (act == 1)).all()
                                                                   and (act.sum(-1) == 1).all()):
                from fleetbench.common import ConfigError

                raise ConfigError(f"action: a one-hot action must be {self._env.spec.num_actions} wide with one 1 and "
                                  "zeros elsewhere for every robot")
            act = act.argmax(-1)
        r = self._env.step(act.cpu().numpy())
        self._result = r
        done = r.terminated | r.truncated
        obs, mask, state = r.obs, r.action_mask, r.state
        if done.any():  # the finished episodes' last observation, not the next episode's first
            info = r.info
            obs, state = obs.copy(), state.copy()
            obs[done], state[done] = info["final_obs"][done], info["final_state"][done]
            fm = info.get("final_action_mask")
            mask = mask.copy()
            mask[done] = fm[done] if fm is not None else True
            self._pending |= done
        out = self._obs_td(obs, mask, state, r.info.get("episode") if done.any() else None)
        e, n = self.batch_size[0], self._env.num_agents
        rew = sum(w * r.reward_terms[k] for k, w in self.weights.items())
        out["robot"].set("reward", torch.as_tensor(rew[..., None], dtype=torch.float32, device=self.device))
        out["robot"].set("cost", torch.as_tensor(r.cost[..., None], dtype=torch.float32, device=self.device))
        for key, v in (("done", done), ("terminated", r.terminated), ("truncated", r.truncated)):
            flag = torch.as_tensor(v, dtype=torch.bool, device=self.device)[:, None]
            out.set(key, flag)
            out["robot"].set(key, flag[:, None, :].expand(e, n, 1).clone())
        return out

    def _set_seed(self, seed: int | None):
        if seed is not None:
            e = self.batch_size[0]
            self._result = self._env.reset(seed=[int(seed) + k for k in range(e)])
            self._pending[:] = False
        return seed
