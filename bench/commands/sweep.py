"""``fleetbench sweep``: a grid of settings x seeds for one algorithm and scenario, through the run
matrix, with a sensitivity figure and table."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .options import NONNEG, POSITIVE, config_option, out_dir, settings


def add(sub, algos: list[str], scens: list[str]) -> None:
    sw = sub.add_parser("sweep", help="a grid of settings x seeds for one algorithm and scenario, through the matrix, "
                        "with a sensitivity figure and table (docs/plugins.md)")
    sw.add_argument("--algo", required=True, choices=algos, help="registered algorithm")
    sw.add_argument("--scenario", default="navigation-n7", choices=scens, help="registered scenario")
    sw.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                    help="a swept setting (repeatable; the grid is their cross product): an algorithm field, env.FIELD, "
                         "train.FIELD, or scenario=NAME1,NAME2 for fleet sizes (the scaling figure)")
    sw.add_argument("--seeds", type=NONNEG, nargs="+", default=[0, 1], help="seeds per grid point")
    sw.add_argument("--steps", type=POSITIVE, required=True, help="environment steps per run")
    sw.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="settings shared by every run")
    config_option(sw)
    sw.add_argument("--runs", type=out_dir, default=None, help="the sweep's own folder (default runs/sweep-ALGO-SCENARIO)")
    sw.add_argument("--out", type=out_dir, default=None, help="figure and table (default RUNS/figures)")
    sw.add_argument("--backend", default="process", choices=["process", "ray"], help="where the runs train")
    sw.add_argument("--workers", type=POSITIVE, default=None, help="parallel runs (default: the CPU count)")
    sw.set_defaults(func=run)


def run(args) -> int:
    from fleetbench.bench.sweep import parse_grid, plan, sweep

    p = plan(args.algo, args.scenario, parse_grid(args.grid), args.seeds, args.steps, settings(args, as_text=True))
    runs = args.runs or Path("runs") / f"sweep-{args.algo}-{args.scenario}"
    res = sweep(p, runs, backend=args.backend, workers=args.workers, out=args.out,
                echo=lambda s: print(s, file=sys.stderr))
    res.pop("points", None)
    print(json.dumps(res, indent=2))
    return 0
