"""Algorithm registry: ``@register_algorithm(name, ConfigClass)``; third-party plugins via entry points.

A plugin package declares, in its ``pyproject.toml``::

    [project.entry-points."fleetbench.algorithms"]
    my-mappo = "my_package.my_module"

and ``my_package/my_module.py`` registers its algorithm on import::

    from algorithms import MAPPO, MAPPOConfig, register_algorithm
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class MyConfig(MAPPOConfig):
        entropy_coef: float = 0.02

    @register_algorithm("my-mappo", MyConfig)
    class MyMAPPO(MAPPO):
        ...

fleetbench imports every module of the group the first time the registry is read (never a
folder scan, never ``exec``), so ``fleetbench list`` and ``fleetbench train --algo my-mappo`` see it.
"""

from __future__ import annotations

import dataclasses
from importlib import metadata
from typing import Any, Callable

from scenarios.registry import ConfigError, apply_overrides

__all__ = ["register_algorithm", "algorithm_names", "algorithm_entry", "algorithm_config", "ENTRY_POINT_GROUP"]

ENTRY_POINT_GROUP = "fleetbench.algorithms"
_ALGORITHMS: dict[str, tuple[type, type]] = {}
_plugins_loaded = False


def register_algorithm(name: str, config_cls: type) -> Callable[[type], type]:
    if not dataclasses.is_dataclass(config_cls):
        raise TypeError(f"config class for algorithm {name!r} must be a dataclass")

    def deco(cls: type) -> type:
        if name in _ALGORITHMS and _ALGORITHMS[name][0] is not cls:
            raise ValueError(f"algorithm {name!r} is already registered")
        _ALGORITHMS[name] = (cls, config_cls)
        cls.name = name
        return cls

    return deco


def _load_plugins() -> None:
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            ep.load()
        except Exception as exc:  # noqa: BLE001 - a broken plugin must not break the suite
            import warnings

            warnings.warn(f"fleetbench: algorithm plugin {ep.name!r} ({ep.value}) failed to load: {exc}")


def algorithm_names() -> list[str]:
    _load_plugins()
    return sorted(_ALGORITHMS)


def algorithm_entry(name: str) -> tuple[type, type]:
    _load_plugins()
    if name not in _ALGORITHMS:
        raise ConfigError(f"algo: unknown name {name!r}; valid choices: {', '.join(algorithm_names())}")
    return _ALGORITHMS[name]


def algorithm_config(name: str, **overrides: Any):
    _, cfg_cls = algorithm_entry(name)
    return apply_overrides(cfg_cls(), overrides, name)
