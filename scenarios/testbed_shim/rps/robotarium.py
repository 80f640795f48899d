from scenarios.robotarium import Robotarium  # noqa: F401
