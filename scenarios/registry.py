"""Scenario registry: ``@register_scenario(name, ConfigClass)`` and ``make(name, ...)``.

A scenario is an environment class plus a typed dataclass config holding every default once;
what the class must provide is written in ``scenarios/base.py``. Third-party scenarios register
through the entry-point group ``fleetbench.scenarios`` (docs/plugins.md). Overrides are checked by
name and by the config's own ``validate()``; any problem is a :class:`ConfigError` whose one-line
message names the field and the rule.
"""

from __future__ import annotations

import typing
from typing import Any, Callable

from common import ConfigError, Registry, apply_overrides

__all__ = ["ConfigError", "Registry", "register_scenario", "make", "scenario_names", "scenario_config",
           "apply_overrides", "ENTRY_POINT_GROUP"]

ENTRY_POINT_GROUP = "fleetbench.scenarios"
_SCENARIOS = Registry("scenario")


def register_scenario(name: str, config_cls: type) -> Callable[[type], type]:
    """Class decorator registering an environment class under ``name`` with its config dataclass."""
    return _SCENARIOS.register(name, config_cls)


def scenario_names() -> list[str]:
    _SCENARIOS.load_entry_points(ENTRY_POINT_GROUP)
    return _SCENARIOS.names()


def _lookup(name: str) -> tuple[type, type]:
    _SCENARIOS.load_entry_points(ENTRY_POINT_GROUP)
    return _SCENARIOS.lookup(name)


def scenario_config(name: str, **overrides: Any) -> Any:
    """The resolved, validated config of a registered scenario."""
    _, cfg_cls = _lookup(name)
    return apply_overrides(cfg_cls(), overrides, name)


def make(name: str, num_envs: int = 1, seed: int | typing.Sequence[int] = 0, **overrides: Any):
    """Build the batched environment ``name`` with ``num_envs`` environments.

    ``seed`` is an int (each environment then gets its own independent stream derived from it)
    or a sequence of ``num_envs`` per-environment seeds (``env.env_seeds`` shows the ones in use).
    """
    env_cls, _ = _lookup(name)
    if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
        raise ConfigError(f"num_envs: must be an integer >= 1, got {num_envs!r}")
    cfg = scenario_config(name, **overrides)
    return env_cls(cfg, num_envs=num_envs, seed=seed, name=name)
