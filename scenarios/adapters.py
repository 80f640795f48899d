"""Small adapters for external clients that need one (docs/scenarios.md, "Interop").

- ``sb3_action_masks(venv)``: sb3-contrib's MaskablePPO asks a vector env for
  ``env_method("action_masks")``; SuperSuit's Stable-Baselines3 vector env cannot forward it. The
  wrapper answers it from the ``action_mask`` field of the observations it passes through (so
  each mask is the one of the observation the policy sees, including after an autoreset).
- ``episode_info_keys(env)``: the PettingZoo view's ``episode_<metric>`` info keys, for SB3's
  ``VecMonitor(venv, info_keywords=...)``: each finished episode's goal completion, depletion rate,
  mean battery (the benchmark's headline numbers) then land in ``model.ep_info_buffer``.
"""

from __future__ import annotations

import numpy as np


def episode_info_keys(env) -> tuple[str, ...]:
    """``episode_<metric>`` for every episode metric of a PettingZoo view's scenario."""
    return tuple(f"episode_{m}" for m in env.env.spec.episode_metrics)


def sb3_action_masks(venv):
    """Wrap an SB3 ``VecEnv`` whose Dict observations hold ``action_mask`` [num_envs, actions]."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class ActionMasks(VecEnvWrapper):
        def reset(self):
            obs = self.venv.reset()
            self._masks = np.asarray(obs["action_mask"], dtype=bool)
            return obs

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            self._masks = np.asarray(obs["action_mask"], dtype=bool)
            return obs, rewards, dones, infos

        def action_masks(self) -> np.ndarray:
            return self._masks

        def has_attr(self, attr_name: str) -> bool:
            return attr_name == "action_masks" or self.venv.has_attr(attr_name)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            if method_name == "action_masks":
                idx = range(self.num_envs) if indices is None else np.atleast_1d(indices)
                return [self._masks[i] for i in idx]
            return self.venv.env_method(method_name, *args, indices=indices, **kwargs)

    return ActionMasks(venv)
