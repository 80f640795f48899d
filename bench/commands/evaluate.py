"""``fleetbench eval``: greedy evaluation of a run's checkpoint."""

from __future__ import annotations

import json
import sys

from .options import POSITIVE, out_file, seed_option, device_option


def add(sub, algos: list[str], scens: list[str]) -> None:
    ev = sub.add_parser("eval", help="greedy evaluation of a run's checkpoint")
    ev.add_argument("--run", required=True, help="run directory, or pretrained:SCENARIO for a shipped policy")
    ev.add_argument("--episodes", type=POSITIVE, default=64, help="evaluation episodes (one env each)")
    seed_option(ev, 12345, "seed of the evaluation episodes")
    device_option(ev)
    ev.add_argument("--out", type=out_file, default=None,
                    help="JSON with per-episode metrics and spread (default: RUN/eval.json, or eval_SCENARIO.json here for a shipped policy)")
    ev.set_defaults(func=run)


def run(args) -> int:
    from fleetbench.bench.policy_io import eval_run

    res = eval_run(args.run, episodes=args.episodes, seed=args.seed, device=args.device, out=args.out)
    print(f"fleetbench: wrote {res['written']} (per-episode metrics and their spread)", file=sys.stderr)
    print(json.dumps(res, indent=2, default=float))
    return 0
