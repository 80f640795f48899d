"""fleetbench algorithms: the plugin registry of MAPPO variants (issue 4; not built yet)."""
