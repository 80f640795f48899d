from fleetbench.scenarios.robotarium import create_si_to_uni_dynamics_with_backwards_motion, create_si_to_uni_mapping  # noqa: F401
