"""The predictor as a ``torch.nn.Module`` (kept apart so that the simulator itself never imports torch)."""

from __future__ import annotations

import torch
from torch import nn


class EnergyPredictor(nn.Module):
    """MLP 11 -> 64 -> 64 -> 32 -> 1 with ReLU; raw features in, power in mW out (7,041 parameters)."""

    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(11, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(),
                                 nn.Linear(64, 32), nn.ReLU(), nn.Linear(32, 1))
        self.register_buffer("in_mean", torch.zeros(11, dtype=torch.float64))
        self.register_buffer("in_std", torch.ones(11, dtype=torch.float64))
        self.register_buffer("out_mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("out_std", torch.ones((), dtype=torch.float64))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = ((x.to(torch.float64) - self.in_mean) / self.in_std).to(self.net[0].weight.dtype)
        return self.net(z)[..., 0].to(torch.float64) * self.out_std + self.out_mean
