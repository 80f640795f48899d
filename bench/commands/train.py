"""``fleetbench train``: train an algorithm on a scenario (re-running resumes)."""

from __future__ import annotations

import json
import sys

from .options import NONNEG, POSITIVE, config_option, device_option, out_dir, settings


def add(sub, algos: list[str], scens: list[str]) -> None:
    tr = sub.add_parser("train", help="train an algorithm on a scenario (re-running resumes)")
    tr.add_argument("--algo", choices=algos, help="registered algorithm (required unless --from)")
    tr.add_argument("--scenario", choices=scens, help="registered scenario (required unless --from)")
    tr.add_argument("--seed", type=NONNEG, default=None, help="random seed (default 0, or the --from run's)")
    tr.add_argument("--from", dest="from_run", default=None, metavar="RUN",
                    help="start from a run's config.json (algorithm, scenario, seed and every setting); --config, "
                         "--set, --algo, --scenario and --seed change it; give a new --out")
    config_option(tr)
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
    from fleetbench.bench.identity import resolve, settings_of_run
    from fleetbench.bench.trainer import train
    from fleetbench.common import ConfigError
    from fleetbench.common.rundir import RunDir

    algo, scenario, seed, base = args.algo, args.scenario, args.seed, {}
    if args.from_run:
        meta = RunDir(args.from_run).read_config()
        if meta is None:
            raise ConfigError(f"from: {args.from_run} has no config.json (not a run directory)")
        if args.out is None:
            raise ConfigError(f"out: required with --from: a new folder for the run made from {args.from_run}")
        r_algo, r_scen, r_seed, base = settings_of_run(meta)
        if args.algo not in (None, r_algo):  # another arm: its own defaults and mask, the run's other settings
            base = {k: v for k, v in base.items() if k.startswith(("env.", "train.")) and k != "env.mask"}
        algo, scenario = args.algo or r_algo, args.scenario or r_scen
        seed = r_seed if args.seed is None else args.seed
    for name, value in (("algo", algo), ("scenario", scenario)):
        if value is None:
            raise ConfigError(f"{name}: required (give --{name}, or --from RUN)")
    seed = 0 if seed is None else seed
    spec = resolve(algo, scenario, seed, {**base, **settings(args)}, device=args.device)
    out = args.out or f"runs/{algo}/{scenario}/seed{seed}"
    summary = train(spec, args.steps, out, device=args.device, progress=not args.quiet,
                    echo=lambda s: print(s, file=sys.stderr), stop_after=args.stop_after, wait=args.wait)
    print(json.dumps(summary, indent=2, default=float))
    return 0
