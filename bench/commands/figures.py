"""``fleetbench figures``: regenerate tables, figures and REPORT.md from existing runs only."""

from __future__ import annotations

import json
from pathlib import Path

from .options import out_dir


def add(sub, algos: list[str], scens: list[str]) -> None:
    fg = sub.add_parser("figures", help="regenerate tables, figures and REPORT.md from existing runs only")
    fg.add_argument("--runs", required=True, help="folder of run directories")
    fg.add_argument("--out", type=out_dir, default=None,
                    help="tables, figures and REPORT.md (default: a profile's own folder when RUNS is its runs "
                         "folder: paper_figures for results/standard, paper_figures/answer for results/answer; "
                         "RUNS/figures otherwise)")
    fg.add_argument("--strict", action="store_true", help="refuse (exit 2) if any run directory cannot be read, "
                    "instead of warning and listing it in REPORT.md")
    fg.add_argument("--finished-only", action="store_true",
                    help="only runs with DONE: what a fresh clone holds while a matrix still trains here")
    fg.add_argument("--deploy", default=None,
                    help="deployment data from `testbed compare` for the Figure 8 / Table 9 analogues (default: "
                         "results/deploy.json for a profile's own runs folder, none otherwise: a user's runs never "
                         "get the committed deployment mixed in unless asked)")
    fg.set_defaults(func=run)


def run(args) -> int:
    from fleetbench.bench.reproduce import PROFILES, default_dirs, figures_for

    # A profile's own runs folder gets that profile's name and figures folder (so this writes what
    # `reproduce --profile P` writes: for `standard`, paper_figures/); anything else gets its own.
    here = Path(args.runs).resolve()
    prof = next((p for p in PROFILES.values() if default_dirs(p)[0].resolve() == here), None)
    out = args.out or (default_dirs(prof)[1] if prof else Path(args.runs) / "figures")
    from fleetbench.common import files

    with files.root(out):  # a computed default as well as a named one
        deploy = args.deploy if args.deploy is not None else ("results/deploy.json" if prof is not None else None)
        res = figures_for(prof, args.runs, out, deploy=deploy, strict=args.strict, finished_only=args.finished_only)
    print(json.dumps(res, indent=2))
    return 0
