"""fleetbench verbs: the command line (one module per command in ``commands/``), the trainer, run
identity and evaluation, run matrices (process pool, Ray), profiles, studies, benchmarks and export."""
