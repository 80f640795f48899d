"""Scarce navigation: the battery constraint binds at the optimum.

Navigation (environment v2, same reward terms, masks, predictor and battery model) with a fleet
whose robots start a mission partly discharged: each robot's battery is drawn per episode
uniformly from [0.30, 0.60] of the mission budget (docs/scenarios.md, "Scarce navigation"). With
the layout's start-goal distances (mean about 1 m) about a quarter of the robots cannot reach
their goals on what they have. Driving on until the battery is spent gets a robot closer than
stopping at its reserve, so the task-greedy policy earns more task reward than the safe one and
depletes: a method must give task reward up to keep the constraint, and how much it gives up,
and how often it still depletes, can be measured after convergence.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from .navigation import NavigationConfig, NavigationEnv
from .policies import ReserveKeeping
from .registry import register_family

__all__ = ["ScarceNavigationConfig", "ScarceNavigationEnv"]


@dataclass(frozen=True)
class ScarceNavigationConfig(NavigationConfig):
    """Navigation's defaults but the initial batteries: uniform in [0.30, 0.60] per robot and episode."""

    initial_battery: float = 0.60
    initial_battery_spread: float = 0.30


@register_family("navigation-scarce", ScarceNavigationConfig)
class ScarceNavigationEnv(NavigationEnv):
    """Navigation whose intended strategy keeps a reserve: go-to-goal that stops where one more
    step would take its battery below b_mask (scenarios.policies.ReserveKeeping)."""

    #: The intended strategy at the safety layer's own limit: with a mask on (SEA-MAPPO, action
    #: replacement), go-to-goal that drives until the mask stops it keeps the constraint too, with
    #: the mask's floor (b_crit plus the predictor's lag transient for "paper") instead of b_mask.
    #: Which of the two floors a reward prefers is its business (SEA-MAPPO's readiness term pays
    #: for b_mask); either is the task done safely. Without a mask it depletes (infeasible).
    intended_variants = ("task-greedy",)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.spec = dataclasses.replace(self.spec, constraint_binds=True)

    def scripted_policy(self, seed: int = 0):
        return ReserveKeeping(seed=seed)
