"""The ``fleetbench`` command line: one parser, its commands from :mod:`fleetbench.bench.commands`.

Bad input prints one line ``fleetbench: error: <field>: <rule>`` and exits with code 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# One BLAS thread: at these matrix sizes a second OpenBLAS thread costs more than it gives (on this
# 2-core machine its spinning halves the simulator's speed); set before numpy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# Torch's OpenMP threads sleep when idle instead of spinning: on a core shared with another busy
# process a spinning thread steals the time the other threads wait for (docs/performance.md,
# "Threads"); set before torch is first imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .commands import COMMANDS  # noqa: E402
from .commands.options import Parser  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    import fleetbench
    from fleetbench import scenarios
    from fleetbench.algorithms import algorithm_names

    algos, scens = algorithm_names(), scenarios.scenario_names()
    p = Parser(prog="fleetbench", description="Safe, energy-aware multi-robot RL benchmark (docs/ and README.md).")
    p.add_argument("--version", action="version", version=f"%(prog)s {fleetbench.__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"{__package__}.commands.{name}").add(sub, algos, scens)
    return p


def main(argv: list[str] | None = None) -> int:
    from fleetbench.common import ConfigError

    from fleetbench.common import files

    parser = build_parser()
    args = parser.parse_args(argv)
    # The folders the user named: nothing fleetbench writes below them follows a link (common/files.py)
    named = [v for k in ("out", "runs", "run", "export_dir") if isinstance(v := getattr(args, k, None), str)
             and not v.startswith("pretrained:")]
    try:
        with files.root(*named):
            return args.func(args)
    except ConfigError as exc:  # includes TelemetryError
        print(f"fleetbench: error: {' '.join(str(exc).split())}", file=sys.stderr)  # one line, whatever it quotes
        return 2
    except OSError as exc:
        import errno

        if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES):
            # results go to a temporary file renamed into place, logs are appended: what was there before is intact
            where = f" writing {exc.filename}" if exc.filename else ""
            print(f"fleetbench: error: {exc.strerror}{where}; what was written before is intact", file=sys.stderr)
            return 2
        if exc.filename is None:  # not about a file the user gave: a bug to report, with its traceback
            raise
        # a folder where a file must be (eval.json, DONE, metrics.jsonl), a file where a folder must be
        print(f"fleetbench: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
