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

    # the entropy coefficient falls linearly from entropy_coef to this share of it over the run's
    # budget (1.0 = constant, MAPPO's schedule): the ``entropy_coef_now`` hook, fed ``budget_updates``
    entropy_final: float = 1.0

    def validate(self) -> None:
        super().validate()
        if not 0 <= self.entropy_final <= 1:
            from common import ConfigError

            raise ConfigError(f"entropy_final: must be in [0, 1], got {self.entropy_final!r}")


@register_algorithm("ippo", IPPOConfig)
class IPPO(MAPPO):
    """Decentralised critic: V(o_i) instead of V(s_i)."""

    def inputs(self, obs, state):
        obs, _ = super().inputs(obs, state)
        return obs, obs

    def entropy_coef_now(self) -> float:
        if self.cfg.entropy_final == 1.0 or not self.budget_updates:
            return self.cfg.entropy_coef
        frac = min(1.0, self.updates_done / max(1, self.budget_updates - 1))
        return self.cfg.entropy_coef * (1.0 - (1.0 - self.cfg.entropy_final) * frac)
