from fleetbench.scenarios.robotarium import create_clf_unicycle_position_controller  # noqa: F401
