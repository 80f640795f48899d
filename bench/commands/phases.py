"""``fleetbench phases``: training by phase from run directories: goal completion and depletions per
robot-episode in the first quarter, last half and last quarter, and the final evaluation."""

from __future__ import annotations



def add(sub, algos: list[str], scens: list[str]) -> None:
    ph = sub.add_parser("phases", help="training by phase from run directories: goal completion and depletions "
                        "per robot-episode in the first quarter, last half and last quarter, and the final eval")
    ph.add_argument("--runs", required=True, help="folder of run directories")
    ph.add_argument("--out", default=None, help="also write the Markdown table to this file")
    ph.add_argument("--strict", action="store_true", help="fail on any unreadable run directory")
    ph.set_defaults(func=run)


def run(args) -> int:
    from fleetbench.analysis.runs import read_runs
    from fleetbench.analysis.tables import phase_table

    from fleetbench.common import ConfigError, atomic_write_text

    runs = read_runs(args.runs, strict=args.strict)
    if not runs:
        raise ConfigError(f"runs: no run directories under {args.runs}")
    text = phase_table(runs).markdown()
    print(text, end="")
    if args.out:
        atomic_write_text(args.out, text)
    return 0
