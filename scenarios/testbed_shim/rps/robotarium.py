from fleetbench.scenarios.robotarium import Robotarium  # noqa: F401
