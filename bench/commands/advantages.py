"""``fleetbench advantages``: a constrained run's advantages by battery margin and action (does its
cost signal reach the policy?)."""

from __future__ import annotations

import json

from .options import device_option


def add(sub, algos: list[str], scens: list[str]) -> None:
    adv = sub.add_parser("advantages", help="a constrained run's advantages by battery margin and action "
                                            "(does its cost signal reach the policy?)")
    adv.add_argument("--run", required=True, help="run directory of a Lagrangian arm (with its checkpoints)")
    device_option(adv)
    adv.set_defaults(func=run)


def run(args) -> int:
    from fleetbench.bench.advantages import advantage_bands

    print(json.dumps(advantage_bands(args.run, device=args.device), indent=2))
    return 0
