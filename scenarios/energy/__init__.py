"""GTernal energy: the physical power model, telemetry, the autoregressive predictor, battery safety.

    from fleetbench.scenarios.energy import load_predictor
    model = load_predictor()            # torch.nn.Module, normalisation included, shipped weights
"""

from .physics import GTERNAL, GTernalConstants, PowerModel, RobotParams, sample_robot_params
from .predictor import (FEATURES, LAGS, SHIPPED_WEIGHTS, NumpyPredictor, evaluate, features_from_telemetry,
                        load_numpy_predictor, load_predictor, r2_score)
from .telemetry import TRIALS, TelemetryError, generate_telemetry, load_telemetry, write_telemetry

__all__ = ["GTERNAL", "GTernalConstants", "PowerModel", "RobotParams", "sample_robot_params", "FEATURES", "LAGS",
           "SHIPPED_WEIGHTS", "NumpyPredictor", "evaluate", "features_from_telemetry", "load_numpy_predictor",
           "load_predictor", "r2_score", "TRIALS", "TelemetryError", "generate_telemetry", "load_telemetry",
           "write_telemetry"]
