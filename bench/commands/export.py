"""``fleetbench export``: a trained policy as a Robotarium testbed submission (main.py + policy.npz)."""

from __future__ import annotations

import json


def add(sub, algos: list[str], scens: list[str]) -> None:
    ex = sub.add_parser("export", help="a trained policy as a Robotarium testbed submission (main.py + policy.npz)")
    ex.add_argument("--run", required=True, help="run directory, or pretrained:SCENARIO for a shipped policy")
    ex.add_argument("--out", required=True, help="new or empty folder, or a previous export (docs/deploy.md)")
    ex.add_argument("--scenario", default=None, choices=scens, help="refuse the export if the run's fleet size differs")
    ex.add_argument("--force", action="store_true", help="replace a main.py edited since the last export")
    ex.set_defaults(func=run)


def run(args) -> int:
    from fleetbench.bench.export import export_policy

    print(json.dumps(export_policy(args.run, args.out, args.scenario, force=args.force), indent=2))
    return 0
