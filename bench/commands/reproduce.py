"""``fleetbench reproduce``: run a profile's matrix and regenerate every table, figure and REPORT.md."""

from __future__ import annotations

import sys

from .options import POSITIVE, out_dir


def add(sub, algos: list[str], scens: list[str]) -> None:
    from fleetbench.bench.reproduce import PROFILES

    rp = sub.add_parser("reproduce", help="run a profile's matrix and regenerate every table, figure and REPORT.md")
    rp.add_argument("--profile", default="quick", choices=list(PROFILES), help="budget profile (docs/reproduction.md)")
    rp.add_argument("--runs", type=out_dir, default=None,
                    help="run directories (default runs/PROFILE; standard: results/standard, the v1 answer; answer: "
                         "results/answer, the v2 answer)")
    rp.add_argument("--out", type=out_dir, default=None,
                    help="tables, figures and REPORT.md (default runs/PROFILE/figures; standard: paper_figures; answer: "
                         "paper_figures/answer)")
    rp.add_argument("--backend", default="process", choices=["process", "ray"], help="where the runs train")
    rp.add_argument("--workers", type=POSITIVE, default=None, help="parallel runs (default: the CPU count)")
    rp.add_argument("--plan", action="store_true",
                    help="train nothing: print every job's status (done / partial / new) under --runs, counted, and "
                         "the runs waiting for a pick (a role the main runs fill)")
    rp.set_defaults(func=run)


def run(args) -> int:
    from fleetbench.bench.reproduce import dumps, plan, profile, reproduce

    if args.plan:
        print(dumps(plan(profile(args.profile), args.runs)))
        return 0
    print(dumps(reproduce(args.profile, args.runs, args.out, backend=args.backend, workers=args.workers,
                          echo=lambda s: print(s, file=sys.stderr))))
    return 0
