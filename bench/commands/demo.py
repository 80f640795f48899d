"""``fleetbench demo``: an episode of the scenario's scripted policy: metrics + trajectory PNG."""

from __future__ import annotations

import json

from .options import out_dir, seed_option


def add(sub, algos: list[str], scens: list[str]) -> None:
    d = sub.add_parser("demo", help="an episode of the scenario's scripted policy: metrics + trajectory PNG")
    d.add_argument("--scenario", default="navigation-n7", choices=scens, help="registered scenario")
    seed_option(d)
    d.add_argument("--out", type=out_dir, default="demo_out", help="output folder")
    d.set_defaults(func=run)


def run(args) -> int:
    from fleetbench.bench.demo import demo

    m = demo(args.scenario, args.seed, args.out)
    print(json.dumps(m, indent=2))
    return 0
