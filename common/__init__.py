"""The floor under fleetbench: what scenarios, algorithms, bench and analysis all use.

Config errors, the plugin registry base, typed override parsing, the entry-point loader and
atomic file writes. It imports nothing of fleetbench; everything else imports downward from here.
"""

from __future__ import annotations

import dataclasses
import math
import os
import types
import typing
from importlib import metadata
from pathlib import Path
from typing import Any, Callable

__all__ = ["ConfigError", "Registry", "apply_overrides", "need", "atomic_write", "atomic_write_text"]


class ConfigError(ValueError):
    """Bad user input: the message is one line naming the field and the rule (CLI exit code 2)."""


def need(config: Any, ok: bool, name: str, rule: str, prefix: str = "") -> None:
    """A ``validate()`` rule: unless ``ok``, the one-line error naming the field, the rule and the
    value (``prefix`` names the section, e.g. ``"train."``)."""
    if not ok:
        raise ConfigError(f"{prefix}{name}: must be {rule}, got {getattr(config, name)!r}")


class Registry:
    """Name -> (class, config dataclass), filled by a class decorator; one per kind of plugin.

    An entry may name its class by reference (``"package.module:Class"``) instead: the config
    class is enough to list it and build its config, and the module (torch, for an algorithm) is
    imported only when the class is looked up. ``fleetbench list`` and ``--help`` start fast."""

    def __init__(self, kind: str):
        self.kind = kind
        self.entries: dict[str, tuple[type | str, type]] = {}
        self._loaded: set[str] = set()

    def register(self, name: str, config_cls: type, target: str | None = None) -> Callable[[type], type]:
        if not dataclasses.is_dataclass(config_cls):
            raise TypeError(f"config class for {self.kind} {name!r} must be a dataclass")
        if target is not None:
            if name in self.entries and self.entries[name][0] != target:
                raise ValueError(f"{self.kind} {name!r} is already registered")
            self.entries[name] = (target, config_cls)
            return lambda cls: cls

        def deco(cls: type) -> type:
            old = self.entries.get(name, (cls,))[0]
            if old is not cls and old != f"{cls.__module__}:{cls.__qualname__}":
                raise ValueError(f"{self.kind} {name!r} is already registered")
            self.entries[name] = (cls, config_cls)
            return cls

        return deco

    def names(self) -> list[str]:
        return sorted(self.entries)

    def config_class(self, name: str) -> type:
        """The config class alone (never imports a class registered by reference)."""
        return self._entry(name)[1]

    def lookup(self, name: str) -> tuple[type, type]:
        cls, config_cls = self._entry(name)
        if isinstance(cls, str):
            import importlib

            module, _, attr = cls.partition(":")
            cls = getattr(importlib.import_module(module), attr)
            self.entries[name] = (cls, config_cls)
        return cls, config_cls

    def _entry(self, name: str) -> tuple[type | str, type]:
        if name not in self.entries:
            raise ConfigError(f"{self.kind}: unknown name {name!r}; valid choices: {', '.join(self.names())}")
        return self.entries[name]

    def load_entry_points(self, group: str) -> None:
        """Import every module of the entry-point ``group`` once (each registers itself on import).

        Never a folder scan, never ``exec``; a broken plugin warns instead of breaking the suite."""
        if group in self._loaded:
            return
        self._loaded.add(group)
        for ep in metadata.entry_points(group=group):
            try:
                ep.load()
            except Exception as exc:  # noqa: BLE001
                import warnings

                warnings.warn(f"fleetbench: {self.kind} plugin {ep.name!r} ({ep.value}) failed to load: {exc}")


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
    if hint in (int, float) and isinstance(value, _numpy_number("integer")) and not isinstance(value, bool):
        value = int(value)  # np.int64(5) is 5, as "5" from the command line is
    elif hint is float and isinstance(value, _numpy_number("floating")):
        value = float(value)
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint is int and (isinstance(value, bool) or not isinstance(value, int)):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ConfigError(f"{owner}.{field.name}: expected int, got {value!r}")
    if hint is float and not isinstance(value, (int, float)):
        raise ConfigError(f"{owner}.{field.name}: expected float, got {value!r}")
    if origin is tuple and isinstance(value, list):  # a config file's or config.json's array
        value = tuple(value)
    if origin is tuple and isinstance(value, str):
        try:
            return tuple(float(v) for v in value.strip("()[] ").split(","))
        except ValueError:
            raise ConfigError(f"{owner}.{field.name}: expected comma-separated numbers, got {value!r}") from None
    return value


def _numpy_number(kind: str) -> tuple[type, ...]:
    """numpy's integer or floating scalar type, if numpy is already imported (never imported here)."""
    import sys

    np = sys.modules.get("numpy")
    return (getattr(np, kind),) if np is not None else ()


def _finite(field: dataclasses.Field, value: Any, owner: str) -> Any:
    """Numeric settings must be finite: inf and nan pass ``> 0`` style rules and then poison the run."""
    nums = value if isinstance(value, tuple) else (value,)
    for v in nums:
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"{owner}.{field.name}: must be finite, got {value!r}")
    return value


def apply_overrides(config: Any, overrides: dict[str, Any], owner: str) -> Any:
    """Return ``config`` with ``overrides`` applied and validated (unknown keys list the valid ones)."""
    fields = {f.name: f for f in dataclasses.fields(config) if f.init}  # init=False fields are derived
    hints = typing.get_type_hints(type(config))
    changes = {}
    for key, value in overrides.items():
        if key not in fields:
            import difflib

            near = difflib.get_close_matches(key, list(fields), n=1, cutoff=0.6)
            hint = f"did you mean {near[0]!r}? " if near else ""
            raise ConfigError(f"{owner}: unknown config key {key!r}; {hint}valid keys: {', '.join(sorted(fields))}")
        changes[key] = _finite(fields[key], _coerce(fields[key], hints.get(key), value, owner), owner)
    new = dataclasses.replace(config, **changes)
    if hasattr(new, "validate"):
        new.validate()
    return new


# --- files (common/files.py: writes that follow no link below the folder the user named) ----------

from .files import atomic_write, atomic_write_bytes, atomic_write_text, default_mode  # noqa: E402
