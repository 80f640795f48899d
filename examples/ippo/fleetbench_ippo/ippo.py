"""IPPO's one hook and its entropy schedule (the config and the registration: ``__init__.py``)."""

from fleetbench.algorithms import MAPPO

__all__ = ["IPPO"]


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
