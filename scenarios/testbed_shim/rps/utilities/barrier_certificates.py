from fleetbench.scenarios.robotarium import create_unicycle_barrier_certificate_with_boundary  # noqa: F401
