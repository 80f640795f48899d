"""Scenario registry: ``@register_scenario(name, ConfigClass)`` and ``make(name, ...)``.

A scenario is an environment class plus a typed dataclass config holding every default once;
what the class must provide is written in ``scenarios/base.py``. Third-party scenarios register
through the entry-point group ``fleetbench.scenarios`` (docs/plugins.md). Overrides are checked by
name and by the config's own ``validate()``; any problem is a :class:`ConfigError` whose one-line
message names the field and the rule.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, Callable

from fleetbench.common import ConfigError, Registry, apply_overrides

__all__ = ["ConfigError", "register_scenario", "register_family", "make", "scenario_names", "scenario_config",
           "scenario_env_version", "ENTRY_POINT_GROUP"]

ENTRY_POINT_GROUP = "fleetbench.scenarios"
_SCENARIOS = Registry("scenario")


def register_scenario(name: str, config_cls: type) -> Callable[[type], type]:
    """Class decorator registering an environment class under ``name`` with its config dataclass."""
    return _SCENARIOS.register(name, config_cls)


def register_family(prefix: str, config_cls: type, sizes=(4, 7, 14)) -> Callable[[type], type]:
    """Class decorator registering ``{prefix}-n{N}`` for every N in ``sizes``: the family's config
    with ``num_agents`` defaulting to N (the only difference between its members)."""
    def deco(cls: type) -> type:
        for n in sizes:
            sized = dataclasses.make_dataclass(f"{config_cls.__name__}N{n}", [("num_agents", int, n)],
                                               bases=(config_cls,), frozen=True)
            sized.__module__ = config_cls.__module__
            sized.__doc__ = f"{config_cls.__name__} at N = {n}."
            _SCENARIOS.register(f"{prefix}-n{n}", sized)(cls)
        return cls

    return deco


def scenario_env_version(name: str) -> int:
    """The environment version of scenario ``name`` (its class's ``env_version``): what its episodes
    mean, recorded in every run of it."""
    return int(getattr(_lookup(name)[0], "env_version", 1))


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
