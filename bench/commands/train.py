"""``fleetbench train``: train an algorithm on a scenario (re-running resumes)."""

from __future__ import annotations

import json
import sys

from .options import POSITIVE, out_dir, seed_option, device_option, parse_overrides


def add(sub, algos: list[str], scens: list[str]) -> None:
    tr = sub.add_parser("train", help="train an algorithm on a scenario (re-running resumes)")
    tr.add_argument("--algo", required=True, choices=algos, help="registered algorithm")
    tr.add_argument("--scenario", required=True, choices=scens, help="registered scenario")
    seed_option(tr)
    tr.add_argument("--steps", type=POSITIVE, required=True,
                    help="environment steps (each env step = all N robots); rounded up to whole updates")
    tr.add_argument("--out", type=out_dir, default=None, help="run directory (default runs/ALGO/SCENARIO/seedS)")
    tr.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override: algorithm field, env.FIELD (scenario) or train.FIELD (trainer); see `fleetbench list`")
    device_option(tr)
    tr.add_argument("--quiet", action="store_true", help="no progress display")
    tr.add_argument("--stop-after", type=POSITIVE, default=None, metavar="UPDATES",
                    help="end this invocation after UPDATES updates (checkpointed); rerun to continue")
    tr.add_argument("--wait", action="store_true",
                    help="if another process owns the run directory, wait for it instead of failing")
    tr.set_defaults(func=run)


def run(args) -> int:
    from fleetbench.bench.identity import resolve
    from fleetbench.bench.trainer import train

    spec = resolve(args.algo, args.scenario, args.seed, parse_overrides(args.set), device=args.device)
    out = args.out or f"runs/{args.algo}/{args.scenario}/seed{args.seed}"
    summary = train(spec, args.steps, out, device=args.device, progress=not args.quiet,
                    echo=lambda s: print(s, file=sys.stderr), stop_after=args.stop_after, wait=args.wait)
    print(json.dumps(summary, indent=2, default=float))
    return 0
