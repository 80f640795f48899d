"""One module per ``fleetbench`` command. Each has ``add(sub, algos, scens)``, which adds its
parser (and subparsers) to ``sub`` with ``func`` set to the function that runs it; the shared
parser pieces are in :mod:`.options`. A new command is one module here and its name below (the
order of ``fleetbench --help``)."""

COMMANDS = ("demo", "bench", "energy", "train", "evaluate", "advantages", "render", "export", "testbed", "reproduce",
            "sweep", "tune", "figures", "phases", "check", "audit", "listing")
