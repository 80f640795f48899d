"""IPPO as a fleetbench plugin: independent PPO, i.e. MAPPO whose critic sees only the agent's own
observation instead of the centralised state (a standard baseline against CTDE: paper 2.1).

Everything else, the recurrent actor, PPO, GAE, ValueNorm, checkpoints, comes from MAPPO; the
difference is one hook, ``inputs``. Registered through the entry point in pyproject.toml, so
``fleetbench train --algo ippo`` finds it once this package is installed.

The registration names the class by reference (``target=``): listing the plugin or building its
config imports this module only, and ``ippo.py`` (torch with it) loads when a run is built. A
plugin may register with the decorator instead (``@register_algorithm("ippo", IPPOConfig)`` on
the class); then ``fleetbench list`` pays for importing torch.
"""

from dataclasses import dataclass

from fleetbench.algorithms import EAMAPPOConfig, register_algorithm

__all__ = ["IPPOConfig"]


@dataclass(frozen=True)
class IPPOConfig(EAMAPPOConfig):
    """EA-MAPPO's reward weights and battery observation; every other default is MAPPO's."""

    # the entropy coefficient falls linearly from entropy_coef to this share of it over the run's
    # budget (1.0 = constant, MAPPO's schedule): the ``entropy_coef_now`` hook, fed ``budget_updates``
    entropy_final: float = 1.0

    def validate(self) -> None:
        super().validate()
        if not 0 <= self.entropy_final <= 1:
            from fleetbench.common import ConfigError

            raise ConfigError(f"entropy_final: must be in [0, 1], got {self.entropy_final!r}")


register_algorithm("ippo", IPPOConfig, target="fleetbench_ippo.ippo:IPPO")
