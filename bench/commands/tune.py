"""``fleetbench tune``: TPE over an arm's own key parameters (its config's tuning_space), the same
objective and budget for every arm; resumable."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .options import NONNEG, POSITIVE, config_option, out_dir, settings


def add(sub, algos: list[str], scens: list[str]) -> None:
    tu = sub.add_parser("tune", help="TPE over an arm's own key parameters (its config's tuning_space), the same "
                        "objective and budget for every arm; resumable (docs/algorithms.md, \"Tuning\")")
    tu.add_argument("--algo", required=True, choices=algos, help="registered algorithm")
    tu.add_argument("--scenario", default="navigation-n7", choices=scens, help="registered scenario")
    tu.add_argument("--trials", type=POSITIVE, default=8, help="completed trials to reach")
    tu.add_argument("--steps", type=POSITIVE, required=True, help="environment steps per trial")
    tu.add_argument("--seed", type=NONNEG, default=1000,
                    help="the trials' seed (keep it apart from the evaluation seeds 0-4)")
    tu.add_argument("--space", action="append", default=[], metavar="KEY=LOW:HIGH[:log]",
                    help="search this instead of the config's tuning_space (repeatable)")
    tu.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="settings shared by every trial")
    config_option(tu)
    tu.add_argument("--runs", type=out_dir, default=None, help="the study's folder (default runs/tune/ALGO-SCENARIO)")
    tu.add_argument("--confirm-seeds", type=NONNEG, default=2,
                    help="retrain the best trials and the untuned setting on this many further seeds; the best "
                         "mean wins (0: no confirmation)")
    tu.add_argument("--confirm-top", type=POSITIVE, default=2, help="how many of the best trials to confirm")
    tu.add_argument("--objective", default="constrained", choices=("constrained", "a2"),
                    help="what the trials maximise (bench/objectives.py); refused where a scripted strategy games it")
    tu.set_defaults(func=run)


def _parse_space(pairs: list[str]) -> dict | None:
    from fleetbench.common import ConfigError

    if not pairs:
        return None
    out = {}
    for pair in pairs:
        key, _, rng = pair.partition("=")
        parts = rng.split(":")
        try:
            lo, hi = float(parts[0]), float(parts[1])
        except (ValueError, IndexError):
            raise ConfigError(f"space: {pair!r} is not KEY=LOW:HIGH[:log]") from None
        out[key] = (lo, hi, parts[2] if len(parts) > 2 else "linear")
    return out


def run(args) -> int:
    from fleetbench.bench.studies import tune

    runs = args.runs or Path("runs") / "tune" / f"{args.algo}-{args.scenario}"
    res = tune(Path(runs), args.algo, args.scenario, args.trials, args.steps, settings(args, as_text=True),
               seed=args.seed, space=_parse_space(args.space), echo=lambda s: print(s, file=sys.stderr),
               confirm_seeds=args.confirm_seeds, confirm_top=args.confirm_top, objective=args.objective)
    res.pop("all", None)
    print(json.dumps(res, indent=2))
    return 0
