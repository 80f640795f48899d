from fleetbench.scenarios.robotarium import at_pose, at_position, generate_initial_conditions  # noqa: F401
