"""fleetbench analysis: tables and figures from run directories (issue 5; not built yet)."""
