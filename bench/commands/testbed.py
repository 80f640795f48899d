"""``fleetbench testbed``: run an export's unchanged main.py on a classic Robotarium simulator."""

from __future__ import annotations

import json
import sys

from .options import POSITIVE, out_file, seed_option


def add(sub, algos: list[str], scens: list[str]) -> None:
    from fleetbench.bench.deploy import DEFAULT_RUNS

    tb = sub.add_parser("testbed", help="run an export's unchanged main.py on a classic Robotarium simulator")
    tbsub = tb.add_subparsers(dest="what", required=True, metavar="WHAT")
    tbr = tbsub.add_parser("run", help="fleetbench's simulator through the rps shim, or --official")
    tbr.add_argument("export_dir", help="a folder written by `fleetbench export`")
    seed_option(tbr, 0, "FLEETBENCH_SEED: the layouts of the episodes")
    tbr.add_argument("--episodes", type=POSITIVE, default=1, help="FLEETBENCH_EPISODES")
    tbr.add_argument("--official", action="store_true",
                     help="use the installed official simulator (robotarium-python-simulator) instead of the shim")
    tbr.add_argument("--trust", action="store_true",
                     help="run a main.py that differs from the one fleetbench writes (an export is code: yours only)")
    tbr.set_defaults(func=run)
    tbc = tbsub.add_parser("compare", help="policies in fleetbench's simulator, on the shim and on the official "
                           "simulator, side by side (the Figure 8 / Table 9 analogues)")
    tbc.add_argument("--runs", nargs="+", default=list(DEFAULT_RUNS), help="runs or pretrained:SCENARIO")
    tbc.add_argument("--episodes", type=POSITIVE, default=10, help="episodes per run and simulator")
    seed_option(tbc, 0, "seed of the layouts")
    tbc.add_argument("--out", type=out_file, default="results/deploy.json", help="the data file")
    tbc.add_argument("--figures", default="paper_figures", help="write fig8/table9 here too ('' for none)")
    tbc.add_argument("--no-official", action="store_true", help="skip the official simulator even where it is installed")
    tbc.set_defaults(func=run_compare)


def run(args) -> int:
    from fleetbench.bench.export import testbed_run

    res = testbed_run(args.export_dir, seed=args.seed, episodes=args.episodes, official=args.official, trust=args.trust)
    for line in res.pop("testbed_output"):  # what the simulator itself printed (its debug output)
        print(line, file=sys.stderr)
    print(json.dumps(res))
    return 0


def run_compare(args) -> int:
    from pathlib import Path

    from fleetbench.analysis.deploy import make_deploy_outputs

    from fleetbench.bench.deploy import deploy_compare, write_compare

    res = deploy_compare(args.runs, episodes=args.episodes, seed=args.seed, official=False if args.no_official else None,
                         echo=lambda s: print(s, file=sys.stderr))
    path = write_compare(res, args.out)
    files = make_deploy_outputs(res, Path(args.figures)) if args.figures else []
    print(json.dumps({"data": str(path), "files": files, "official": res["official"]}, indent=2))
    return 0
