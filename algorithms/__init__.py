"""fleetbench algorithms: a registry of recurrent MAPPO variants sharing one core.

    from fleetbench.algorithms import algorithm_entry, algorithm_config
    cls, cfg_cls = algorithm_entry("sea-mappo")

Registered: mappo, ea-mappo, sea-mappo, mappo-replace, mappo-replace-penalty, mappo-lag, mappo-pidlag
(+ entry-point plugins).
"""

from .config import (EAMAPPOConfig, MAPPOConfig, MAPPOLagConfig, MAPPOPIDLagConfig, ReplaceConfig, ReplacePenaltyConfig,
                     SEAMAPPOConfig)
from .registry import ENTRY_POINT_GROUP, algorithm_config, algorithm_entry, algorithm_names, register_algorithm

# The built-ins by reference: listing them or building their configs imports no torch.
for _name, _cfg, _target in (("mappo", MAPPOConfig, "core:MAPPO"), ("ea-mappo", EAMAPPOConfig, "variants:EAMAPPO"),
                             ("sea-mappo", SEAMAPPOConfig, "variants:SEAMAPPO"),
                             ("mappo-replace", ReplaceConfig, "variants:MAPPOReplace"),
                             ("mappo-replace-penalty", ReplacePenaltyConfig, "variants:MAPPOReplacePenalty"),
                             ("mappo-lag", MAPPOLagConfig, "variants:MAPPOLag"),
                             ("mappo-pidlag", MAPPOPIDLagConfig, "variants:MAPPOPIDLag")):
    register_algorithm(_name, _cfg, target=f"{__name__}.{_target}")

#: Names imported on first use (``from algorithms import MAPPO`` imports torch then, not before).
_LAZY = {**dict.fromkeys(("MAPPO", "RecurrentNet", "RolloutBuffer", "ValueNorm", "compute_gae", "masked_categorical"),
                         "core"),
         **dict.fromkeys(("Lagrange", "PIDLagrange"), "lagrange"),
         **dict.fromkeys(("EAMAPPO", "SEAMAPPO", "MAPPOLag", "MAPPOPIDLag", "MAPPOReplace", "MAPPOReplacePenalty"),
                         "variants")}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["MAPPO", "EAMAPPO", "SEAMAPPO", "MAPPOReplace", "MAPPOReplacePenalty", "MAPPOLag", "MAPPOPIDLag",
           "MAPPOConfig", "EAMAPPOConfig", "ReplaceConfig", "ReplacePenaltyConfig",
           "SEAMAPPOConfig", "MAPPOLagConfig", "MAPPOPIDLagConfig", "RecurrentNet", "RolloutBuffer", "ValueNorm",
           "compute_gae", "masked_categorical", "Lagrange", "PIDLagrange", "register_algorithm", "algorithm_names",
           "algorithm_entry", "algorithm_config", "ENTRY_POINT_GROUP"]
