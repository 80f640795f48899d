"""IPPO as a fleetbench plugin: independent PPO, i.e. MAPPO whose critic sees only the agent's own
observation instead of the centralised state (a standard baseline against CTDE: paper 2.1).

Everything else, the recurrent actor, PPO, GAE, ValueNorm, checkpoints, comes from MAPPO; the
difference is one hook, ``inputs``. Registered through the entry point in pyproject.toml, so
``fleetbench train --algo ippo`` finds it once this package is installed.
"""

from dataclasses import dataclass

from algorithms import MAPPO, EAMAPPOConfig, register_algorithm

__all__ = ["IPPO", "IPPOConfig"]


@dataclass(frozen=True)
class IPPOConfig(EAMAPPOConfig):
    """EA-MAPPO's reward weights and battery observation; every other default is MAPPO's."""


@register_algorithm("ippo", IPPOConfig)
class IPPO(MAPPO):
    """Decentralised critic: V(o_i) instead of V(s_i)."""

    def inputs(self, obs, state):
        obs, _ = super().inputs(obs, state)
        return obs, obs
