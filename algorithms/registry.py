"""Algorithm registry: ``@register_algorithm(name, ConfigClass)``; third-party plugins via entry points.

A plugin package declares, in its ``pyproject.toml``::

    [project.entry-points."fleetbench.algorithms"]
    my-mappo = "my_package.my_module"

and ``my_package/my_module.py`` registers its algorithm on import::

    from fleetbench.algorithms import MAPPO, MAPPOConfig, register_algorithm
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

from typing import Any, Callable

from fleetbench.common import Registry, apply_overrides

__all__ = ["register_algorithm", "algorithm_names", "algorithm_entry", "algorithm_config", "ENTRY_POINT_GROUP"]

ENTRY_POINT_GROUP = "fleetbench.algorithms"
_ALGORITHMS = Registry("algo")


def register_algorithm(name: str, config_cls: type, target: str | None = None) -> Callable[[type], type]:
    """A class decorator; or, with ``target="package.module:Class"``, a registration by reference
    (the module, and torch with it, is imported only when the algorithm is built)."""
    if target is not None:
        return _ALGORITHMS.register(name, config_cls, target)
    register = _ALGORITHMS.register(name, config_cls)

    def deco(cls: type) -> type:
        cls.name = name
        return register(cls)

    return deco


def algorithm_names() -> list[str]:
    _ALGORITHMS.load_entry_points(ENTRY_POINT_GROUP)
    return _ALGORITHMS.names()


def algorithm_entry(name: str) -> tuple[type, type]:
    _ALGORITHMS.load_entry_points(ENTRY_POINT_GROUP)
    cls, cfg_cls = _ALGORITHMS.lookup(name)
    cls.name = name
    return cls, cfg_cls


def algorithm_config(name: str, **overrides: Any):
    _ALGORITHMS.load_entry_points(ENTRY_POINT_GROUP)
    return apply_overrides(_ALGORITHMS.config_class(name)(), overrides, name)
