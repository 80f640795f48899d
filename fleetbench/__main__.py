"""``python -m fleetbench ...`` is the ``fleetbench`` command."""

import sys

from fleetbench.bench.cli import main

if __name__ == "__main__":
    sys.exit(main())
