"""fleetbench algorithms: a registry of recurrent MAPPO variants sharing one core.

    from algorithms import algorithm_entry, algorithm_config
    cls, cfg_cls = algorithm_entry("sea-mappo")

Registered: mappo, ea-mappo, sea-mappo, mappo-replace, mappo-replace-penalty, mappo-lag, mappo-pidlag
(+ entry-point plugins).
"""

from .config import (EAMAPPOConfig, MAPPOConfig, MAPPOLagConfig, MAPPOPIDLagConfig, ReplaceConfig, ReplacePenaltyConfig,
                     SEAMAPPOConfig)
from .core import MAPPO, RecurrentNet, RolloutBuffer, ValueNorm, compute_gae, masked_categorical
from .lagrange import Lagrange, PIDLagrange
from .registry import ENTRY_POINT_GROUP, algorithm_config, algorithm_entry, algorithm_names, register_algorithm
from .variants import EAMAPPO, SEAMAPPO, MAPPOLag, MAPPOPIDLag, MAPPOReplace, MAPPOReplacePenalty

__all__ = ["MAPPO", "EAMAPPO", "SEAMAPPO", "MAPPOReplace", "MAPPOReplacePenalty", "MAPPOLag", "MAPPOPIDLag",
           "MAPPOConfig", "EAMAPPOConfig", "ReplaceConfig", "ReplacePenaltyConfig",
           "SEAMAPPOConfig", "MAPPOLagConfig", "MAPPOPIDLagConfig", "RecurrentNet", "RolloutBuffer", "ValueNorm",
           "compute_gae", "masked_categorical", "Lagrange", "PIDLagrange", "register_algorithm", "algorithm_names",
           "algorithm_entry", "algorithm_config", "ENTRY_POINT_GROUP"]
