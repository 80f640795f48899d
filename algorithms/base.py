"""The algorithm interface: what the trainer relies on, and nothing else.

An algorithm is a class registered with ``@register_algorithm(name, ConfigClass)`` (or through
the entry-point group ``fleetbench.algorithms``); the config is a frozen dataclass holding every
default once, with ``validate()``. The trainer builds it as
``cls(cfg, spec, num_envs=E, device=..., seed=...)`` where ``spec`` is the scenario's
:class:`scenarios.base.ScenarioSpec`, and then runs, top to bottom::

    algo.begin(result)                        # a fresh run: result = env.reset()
    loop:
        for _ in range(algo.rollout_length):
            result = env.step(algo.act(result))   # actions [E, N] ints, within result.action_mask if it masks
            rewards = algo.observe(result)        # store the transition; the [E, N] rewards it trains on
        extra = algo.after_rollout(episode_costs) # optional hook (a Lagrange multiplier update); logged
        stats = algo.update(result)               # learn from the stored rollout; logged
    algo.policy(num_envs)(result) -> actions    # a greedy acting session with its own memory (evaluation)

Required: ``act``, ``observe``, ``update``, ``policy``, ``state_dict``/``load_state_dict`` (everything
with state: weights, optimisers, RNGs, hidden states, multipliers, so that a resumed run continues
bitwise) and ``reward(terms) -> [E, N]`` float64 (the weighted sum of the scenario's reward terms
the method optimises; evaluation reports its return). Optional, with defaults here:
``begin``, ``after_rollout``, ``rollout_length``, ``set_budget`` (the trainer tells
the run's budget; ``budget_updates`` / ``budget_env_steps`` hold it).

Config conventions read by the trainer: ``num_envs`` (training environments), ``traits()`` (what
the arm is: :class:`Traits`, recorded in every run's config.json and read by the analysis instead of
the arm's name) and the class-level ``default_mask`` (the scenario's ``mask`` when the user sets
none). The mask rule is part of this contract (:func:`scenario_mask`): an arm whose traits say it
applies the scenario's action mask cannot run with the scenario's ``mask`` "off"; the conformance
kit checks it.

``MAPPO`` (``algorithms/core.py``) implements this for recurrent MAPPO and its variants; a new
method can subclass it and override a hook, or implement this interface from scratch. The
conformance kit (``fleetbench check algorithm NAME``, ``bench.conformance``) tests a plugin
against it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from fleetbench.common import ConfigError

__all__ = ["Algorithm", "Policy", "Traits", "CONSTRAINT_HANDLING", "scenario_mask"]

#: How an arm handles the battery constraint: not at all, by masking its own policy, by a safety
#: layer that replaces rejected actions (Krasowski et al.'s taxonomy), or by a Lagrange multiplier.
CONSTRAINT_HANDLING = ("none", "mask", "replacement", "lagrangian")


@dataclass(frozen=True)
class Traits:
    """What an arm is, declared by its config's ``traits()``: how it handles the constraint and
    what it reads of the step result besides rewards. Runs record it; the report groups arms by it."""

    constraint: str  # one of CONSTRAINT_HANDLING
    uses_mask: bool = False  # samples within result.action_mask (the scenario's mask may not be "off")
    uses_cost: bool = False  # trains on result.cost (a cost critic, a multiplier)

    def __post_init__(self):
        if self.constraint not in CONSTRAINT_HANDLING:
            raise ConfigError(f"traits.constraint: must be one of {', '.join(CONSTRAINT_HANDLING)}, "
                              f"got {self.constraint!r}")

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def scenario_mask(algo: str, cfg: Any, requested: str | None) -> str:
    """The scenario's ``mask`` for a run of ``algo``: the user's ``env.mask``, else the arm's
    ``default_mask``; an arm that applies the mask (``traits().uses_mask``) refuses "off"."""
    mask = requested if requested is not None else type(cfg).default_mask
    if cfg.traits().uses_mask and mask == "off":
        raise ConfigError(f"env.mask: {algo} applies the scenario's action mask, so env.mask cannot be 'off'")
    return mask


class Policy:
    """A greedy acting session: ``__call__(result) -> actions [E, N]``. It keeps its own memory
    (e.g. recurrent hidden states) and starts over for every environment whose ``result.info
    ["done"]`` is set, and for all of them on the first call after ``reset()``."""

    def reset(self) -> None:
        raise NotImplementedError

    def __call__(self, result) -> np.ndarray:
        raise NotImplementedError


class Algorithm:
    """Base class of the interface; see the module docstring."""

    name: str = ""  # set by register_algorithm
    #: The arm's code revision. Bump it (and say why in docs/algorithms.md, "Revisions") when a change
    #: alters what the arm learns: a run records it, and a run or a ``fleetbench tune`` study of another
    #: revision is not this arm's (a resume or a matrix refuses the run, a profile's ``tuned_from`` the
    #: study). Runs and studies made before revisions were recorded read as 1.
    revision: int = 1

    def __init__(self, cfg, spec, num_envs: int, device: str = "cpu", seed: int = 0):
        self.cfg, self.spec, self.num_envs = cfg, spec, num_envs
        self.traits = cfg.traits()
        self.num_agents, self.num_actions = spec.num_agents, spec.num_actions
        self.budget_updates: int | None = None  # the run's budget, once the trainer has said it
        self.budget_env_steps: int | None = None

    @property
    def uses_cost(self) -> bool:
        """Trains on the scenario's cost signal (the config's ``traits().uses_cost``)."""
        return self.traits.uses_cost

    def cost_price(self) -> float:
        """What one unit of the scenario's cost costs in reward units now (a Lagrangian: its
        multiplier); 0 for a method that does not price it. The reward audit reads it."""
        return 0.0

    def cost_discount(self) -> float:
        """The discount of the cost return this method optimises (the reward's gamma by default)."""
        return float(getattr(self.cfg, "gamma", 1.0))

    def set_budget(self, updates: int, env_steps: int) -> None:
        """The run's whole budget (updates, env steps), told by the trainer before the first update
        of every invocation (a schedule over the run, such as an entropy decay, needs it). Not state:
        it comes from the command, so a run resumed with a longer budget follows the new one."""
        self.budget_updates, self.budget_env_steps = int(updates), int(env_steps)

    @property
    def rollout_length(self) -> int:
        """Environment steps (per environment) collected between updates."""
        return int(getattr(self.cfg, "rollout_steps", 1))

    def reward(self, terms: dict[str, np.ndarray]) -> np.ndarray:
        raise NotImplementedError

    def begin(self, result) -> None:
        """A fresh run starts from ``result`` (not called on resume: the state dict holds it)."""

    def act(self, result) -> np.ndarray:
        raise NotImplementedError

    def observe(self, result) -> np.ndarray:
        raise NotImplementedError

    def after_rollout(self, episode_costs: list[float]) -> dict[str, Any]:
        return {}

    def update(self, result) -> dict[str, Any]:
        raise NotImplementedError

    def policy(self, num_envs: int) -> Policy:
        raise NotImplementedError

    def state_dict(self) -> dict:
        raise NotImplementedError

    def load_state_dict(self, sd: dict) -> None:
        raise NotImplementedError
