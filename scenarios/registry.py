"""Scenario registry: ``@register_scenario(name, ConfigClass)`` and ``make(name, ...)``.

A scenario is an environment class plus a typed dataclass config holding every default once.
Overrides are checked by name and by the config's own ``validate()``; any problem is a
:class:`ConfigError` whose one-line message names the field and the rule.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, Callable

__all__ = ["ConfigError", "Registry", "register_scenario", "make", "scenario_names", "scenario_config", "apply_overrides"]


class ConfigError(ValueError):
    """Bad user input: the message is one line naming the field and the rule (CLI exit code 2)."""


class Registry:
    """Name -> (class, config dataclass), filled by a class decorator; one per kind of plugin."""

    def __init__(self, kind: str):
        self.kind = kind
        self.entries: dict[str, tuple[type, type]] = {}

    def register(self, name: str, config_cls: type) -> Callable[[type], type]:
        if not dataclasses.is_dataclass(config_cls):
            raise TypeError(f"config class for {self.kind} {name!r} must be a dataclass")

        def deco(cls: type) -> type:
            if name in self.entries and self.entries[name][0] is not cls:
                raise ValueError(f"{self.kind} {name!r} is already registered")
            self.entries[name] = (cls, config_cls)
            return cls

        return deco

    def names(self) -> list[str]:
        return sorted(self.entries)

    def lookup(self, name: str) -> tuple[type, type]:
        if name not in self.entries:
            raise ConfigError(f"{self.kind}: unknown name {name!r}; valid choices: {', '.join(self.names())}")
        return self.entries[name]


_SCENARIOS = Registry("scenario")


def register_scenario(name: str, config_cls: type) -> Callable[[type], type]:
    """Class decorator registering an environment class under ``name`` with its config dataclass."""
    return _SCENARIOS.register(name, config_cls)


def scenario_names() -> list[str]:
    return _SCENARIOS.names()


def _lookup(name: str) -> tuple[type, type]:
    return _SCENARIOS.lookup(name)


def _coerce(field: dataclasses.Field, hint: Any, value: Any, owner: str) -> Any:
    """Convert strings from the command line to the field's type; reject obvious type mismatches."""
    origin = typing.get_origin(hint)
    if isinstance(value, str) and hint in (int, float, bool):
        try:
            if hint is bool:
                if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError
                return value.lower() in ("true", "1", "yes")
            return hint(value)
        except ValueError:
            raise ConfigError(f"{owner}.{field.name}: expected {hint.__name__}, got {value!r}") from None
    if origin in (typing.Union, types.UnionType) and type(None) in typing.get_args(hint):  # Optional[X]
        if value is None or (isinstance(value, str) and value.lower() == "none"):
            return None
        inner = [a for a in typing.get_args(hint) if a is not type(None)]
        return _coerce(field, inner[0], value, owner) if len(inner) == 1 else value
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint is int and (isinstance(value, bool) or not isinstance(value, int)):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ConfigError(f"{owner}.{field.name}: expected int, got {value!r}")
    if hint is float and not isinstance(value, (int, float)):
        raise ConfigError(f"{owner}.{field.name}: expected float, got {value!r}")
    if origin is tuple and isinstance(value, str):
        try:
            return tuple(float(v) for v in value.strip("()[] ").split(","))
        except ValueError:
            raise ConfigError(f"{owner}.{field.name}: expected comma-separated numbers, got {value!r}") from None
    return value


def apply_overrides(config: Any, overrides: dict[str, Any], owner: str) -> Any:
    """Return ``config`` with ``overrides`` applied and validated (unknown keys list the valid ones)."""
    fields = {f.name: f for f in dataclasses.fields(config) if f.init}  # init=False fields are derived
    hints = typing.get_type_hints(type(config))
    changes = {}
    for key, value in overrides.items():
        if key not in fields:
            raise ConfigError(f"{owner}: unknown config key {key!r}; valid keys: {', '.join(sorted(fields))}")
        changes[key] = _coerce(fields[key], hints.get(key), value, owner)
    new = dataclasses.replace(config, **changes)
    if hasattr(new, "validate"):
        new.validate()
    return new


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
