"""fleetbench verbs: the command line, demos and performance benchmarks (later: trainer, run matrices)."""
