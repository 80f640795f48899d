"""Lagrange multipliers as small objects with a ``state_dict`` (checkpointed with everything else)."""

from __future__ import annotations

from collections import deque

import torch

__all__ = ["Lagrange", "PIDLagrange"]


class Lagrange:
    """Gradient-ascent multiplier (OmniSafe): loss -lambda (Jc - limit), Adam, clamped to [0, upper].

    ``update(mean_episode_cost)`` is called once per training iteration.
    """

    def __init__(self, cost_limit: float, lambda_init: float, lambda_lr: float, upper: float):
        self.cost_limit = cost_limit
        self.upper = upper
        self.param = torch.nn.Parameter(torch.tensor(float(lambda_init)))
        self.optimizer = torch.optim.Adam([self.param], lr=lambda_lr)

    @property
    def value(self) -> float:
        return float(self.param.detach().clamp(0.0, self.upper))

    def update(self, mean_episode_cost: float) -> float:
        self.optimizer.zero_grad()
        loss = -self.param * (mean_episode_cost - self.cost_limit)
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            self.param.clamp_(0.0, self.upper)
        return self.value

    def state_dict(self) -> dict:
        return {"param": self.param.detach().clone(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        with torch.no_grad():
            self.param.copy_(state["param"])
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
