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

from importlib import metadata
from typing import Any, Callable

from scenarios.registry import Registry, apply_overrides

__all__ = ["register_algorithm", "algorithm_names", "algorithm_entry", "algorithm_config", "ENTRY_POINT_GROUP"]

ENTRY_POINT_GROUP = "fleetbench.algorithms"
_ALGORITHMS = Registry("algo")
_plugins_loaded = False


def register_algorithm(name: str, config_cls: type) -> Callable[[type], type]:
    register = _ALGORITHMS.register(name, config_cls)

    def deco(cls: type) -> type:
        cls.name = name
        return register(cls)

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
    return _ALGORITHMS.names()


def algorithm_entry(name: str) -> tuple[type, type]:
    _load_plugins()
    return _ALGORITHMS.lookup(name)


def algorithm_config(name: str, **overrides: Any):
    _, cfg_cls = algorithm_entry(name)
    return apply_overrides(cfg_cls(), overrides, name)
