"""Lagrange multipliers as small objects with a ``state_dict`` (checkpointed with everything else).

One interface: ``value`` and ``update(mean_episode_cost)``, called once per training iteration
with the fleet's mean episode cost (depletion events per episode) against the fleet's limit (the
per-robot limit times N). The rules (``MAPPOLagConfig.lambda_rule``):

- ``"gradient"``: projected gradient ascent on the dual, lambda <- clip(lambda + gain * violation),
  the violation per robot-episode ((cost - limit) / N, so the config's ``lambda_gain`` means the
  same at every N): the step is proportional to the violation (Stooke et al. 2020's Lagrangian
  baseline, the integral term of their PID rule; the classic dual ascent). A violation ten times larger moves lambda ten
  times faster, so the multiplier can respond within a short budget.
- ``"adam"``: OmniSafe's rule (and Safety Gym's PPO-Lagrangian, Ray et al. 2019): Adam on the loss
  -lambda * violation. Adam normalises the gradient, so lambda moves by about ``lr`` per update
  whatever the violation: over 160 updates it is a ramp, not a controller (docs/algorithms.md).
  Kept for fidelity with OmniSafe and with the runs made with it.
- ``"fixed"``: lambda stays at ``lambda_init``: a constant penalty, the probe the penalty envelope
  is drawn with (the best any multiplier schedule could reach at a budget).

:class:`PIDLagrange` is MAPPO-PID-Lag's (Stooke et al. 2020).
"""

from __future__ import annotations

from collections import deque

import torch

__all__ = ["Lagrange", "PIDLagrange", "LAMBDA_RULES"]

LAMBDA_RULES = ("gradient", "adam", "fixed")


class Lagrange:
    """The multiplier of ``rule`` (one of LAMBDA_RULES), clamped to [0, upper]; ``cost_limit`` is
    the fleet's limit per episode and ``robots`` the N that divides a violation for "gradient"."""

    def __init__(self, cost_limit: float, lambda_init: float, lambda_lr: float, upper: float, rule: str = "adam",
                 robots: int = 1):
        if rule not in LAMBDA_RULES:
            raise ValueError(f"lambda_rule: must be one of {', '.join(LAMBDA_RULES)}, got {rule!r}")
        self.cost_limit, self.robots = cost_limit, robots
        self.rule, self.lr, self.upper = rule, float(lambda_lr), float(upper)
        self.param = torch.nn.Parameter(torch.tensor(float(lambda_init)))
        self.optimizer = torch.optim.Adam([self.param], lr=lambda_lr) if rule == "adam" else None

    @property
    def value(self) -> float:
        return float(self.param.detach().clamp(0.0, self.upper))

    def update(self, mean_episode_cost: float) -> float:
        if self.rule == "adam":
            self.optimizer.zero_grad()
            loss = -self.param * (mean_episode_cost - self.cost_limit)
            loss.backward()
            self.optimizer.step()
        elif self.rule == "gradient":
            with torch.no_grad():
                self.param.add_(self.lr * (mean_episode_cost - self.cost_limit) / self.robots)
        with torch.no_grad():
            self.param.clamp_(0.0, self.upper)
        return self.value

    def state_dict(self) -> dict:
        sd = {"param": self.param.detach().clone()}
        if self.optimizer is not None:
            sd["optimizer"] = self.optimizer.state_dict()
        return sd

    def load_state_dict(self, state: dict) -> None:
        with torch.no_grad():
            self.param.copy_(state["param"])
        if self.optimizer is not None:
            self.optimizer.load_state_dict(state["optimizer"])


class PIDLagrange:
    """PID-controlled multiplier (Stooke et al. 2020):

    ``lambda = max(0, kp * EMA(delta) + I + kd * max(0, C_d - C_d[-delay]))`` with
    ``delta = Jc - limit``, ``I <- max(0, I + ki * delta)`` and ``C_d`` the EMA of the cost.
    """

    def __init__(self, cost_limit: float, kp: float, ki: float, kd: float, delay: int, ema: float,
                 upper: float, lambda_init: float = 0.0):
        self.cost_limit, self.kp, self.ki, self.kd, self.ema, self.upper = cost_limit, kp, ki, kd, ema, upper
        self.delay = delay
        self.integral = float(lambda_init)
        self.delta_ema = 0.0
        self.cost_ema = 0.0
        self.history: deque[float] = deque([0.0], maxlen=delay)
        self._value = float(lambda_init)

    @property
    def value(self) -> float:
        return self._value

    def update(self, mean_episode_cost: float) -> float:
        delta = mean_episode_cost - self.cost_limit
        self.integral = max(0.0, self.integral + self.ki * delta)
        self.delta_ema = self.ema * self.delta_ema + (1 - self.ema) * delta
        self.cost_ema = self.ema * self.cost_ema + (1 - self.ema) * mean_episode_cost
        derivative = max(0.0, self.cost_ema - self.history[0])
        self._value = min(self.upper, max(0.0, self.kp * self.delta_ema + self.integral + self.kd * derivative))
        self.history.append(self.cost_ema)
        return self._value

    def state_dict(self) -> dict:
        return {"integral": self.integral, "delta_ema": self.delta_ema, "cost_ema": self.cost_ema,
                "history": list(self.history), "value": self._value}

    def load_state_dict(self, state: dict) -> None:
        self.integral, self.delta_ema, self.cost_ema = state["integral"], state["delta_ema"], state["cost_ema"]
        self.history = deque(state["history"], maxlen=self.delay)
        self._value = state["value"]
