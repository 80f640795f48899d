"""EA-MAPPO, SEA-MAPPO and the Lagrangian baselines as small overrides of :class:`MAPPO`.

Each is registered once, by reference, in ``algorithms/__init__.py`` (so that listing them imports
no torch); what each arm is lives in its config's ``traits()``."""

from __future__ import annotations

import numpy as np

from .core import MAPPO
from .lagrange import Lagrange, PIDLagrange

__all__ = ["EAMAPPO", "SEAMAPPO", "MAPPOReplace", "MAPPOReplacePenalty", "MAPPOLag", "MAPPOPIDLag"]


class EAMAPPO(MAPPO):
    """Energy-aware MAPPO: only the config differs (battery observation, energy and balance terms)."""


class SEAMAPPO(EAMAPPO):
    """Safe energy-aware MAPPO: config only (safety terms, masked softmax, the simulator's mask)."""


class MAPPOReplace(EAMAPPO):
    """Action replacement: config only (unmasked sampling; the scenario's mask replaces rejected moves)."""


class MAPPOReplacePenalty(MAPPOReplace):
    """Action replacement with a reward penalty per intervention: config only (``w_intervene``)."""


class MAPPOLag(EAMAPPO):
    """EA-MAPPO's reward with depletion cost handled by a Lagrange multiplier (OmniSafe's hook): the
    policy maximises (A_r - lambda A_c) / (1 + lambda), with A_r standardised and A_c centred
    (:meth:`MAPPO.cost_advantage`)."""

    def __init__(self, cfg, *args, **kwargs):
        super().__init__(cfg, *args, **kwargs)
        self.multiplier = self.make_multiplier(cfg)
        self._last_jc = None

    def fleet_cost_limit(self) -> float:
        """The limit on the fleet's depletion events per episode: the per-robot limit times N."""
        return self.cfg.cost_limit * self.num_agents

    def make_multiplier(self, cfg):
        lr = cfg.lambda_gain if cfg.lambda_rule == "gradient" else cfg.lambda_lr
        return Lagrange(self.fleet_cost_limit(), cfg.lambda_init, lr, cfg.lambda_upper, rule=cfg.lambda_rule,
                        robots=self.num_agents)

    def cost_price(self) -> float:
        """r - lambda c: the policy's advantage below is this objective's, scaled by 1 / (1 + lambda)."""
        return self.multiplier.value

    def cost_discount(self) -> float:
        return self.cfg.cost_gamma

    def cost_advantage(self, adv_c, reward_adv=None):
        """Centred; with ``cost_scale="reward"`` also divided by the raw reward advantages' standard
        deviation, the factor the standardised A_r was divided by: then (A_r - lambda A_c) is the
        advantage of r - lambda c in one scale, the objective the audit checks and lambda prices."""
        centred = adv_c - adv_c.mean()
        if self.cfg.cost_scale == "reward" and reward_adv is not None:
            return centred / (reward_adv.std() + 1e-8)
        return centred

    def policy_advantage(self, adv_r, adv_c):
        lam = self.multiplier.value
        return (adv_r - lam * adv_c) / (1.0 + lam)

    def entropy_coef_now(self) -> float:
        """The entropy bonus is on the reward side of the Lagrangian, so it is scaled by 1 / (1 + lambda)
        like A_r. Unscaled, a growing multiplier turned the bonus up instead of pricing depletion: on the
        binding scenario at lambda 12 the policy stayed near uniform (entropy 1.4 of ln 5 = 1.61) and its
        cost did not move (docs/algorithms.md, "The entropy bonus under a growing multiplier")."""
        return super().entropy_coef_now() / (1.0 + self.multiplier.value)

    def after_rollout(self, episode_costs: list[float]) -> dict:
        """Once per iteration: update lambda from the mean cost of the episodes that finished."""
        if episode_costs:
            self._last_jc = float(np.mean(episode_costs))
            self.multiplier.update(self._last_jc)
        return {"lambda": self.multiplier.value, "episode_cost_for_lambda": self._last_jc}

    def state_dict(self) -> dict:
        sd = super().state_dict()
        sd["multiplier"] = self.multiplier.state_dict()
        sd["last_jc"] = self._last_jc
        return sd

    def load_state_dict(self, sd: dict) -> None:
        super().load_state_dict(sd)
        self.multiplier.load_state_dict(sd["multiplier"])
        self._last_jc = sd["last_jc"]


class MAPPOPIDLag(MAPPOLag):
    """The same with a PID-controlled multiplier (Stooke et al. 2020)."""

    def make_multiplier(self, cfg):
        if cfg.lambda_rule == "fixed":  # the envelope's probe: the same frozen multiplier as MAPPO-Lag's
            return super().make_multiplier(cfg)
        return PIDLagrange(self.fleet_cost_limit(), cfg.pid_kp, cfg.pid_ki, cfg.pid_kd, cfg.pid_delay, cfg.pid_ema,
                           cfg.lambda_upper, cfg.lambda_init)
