"""``fleetbench render``: an episode of a run's policy: trajectories and batteries (PNG) and an animation (GIF)."""

from __future__ import annotations

import json

from .options import out_file, seed_option


def add(sub, algos: list[str], scens: list[str]) -> None:
    rd = sub.add_parser("render", help="an episode of a run's policy: trajectories and batteries (PNG) and an animation (GIF)")
    rd.add_argument("--run", required=True, help="run directory, or pretrained:SCENARIO for a shipped policy")
    rd.add_argument("--out", type=out_file, default=None, help="PNG to write (default: in the run directory)")
    seed_option(rd, 0, "seed of the episode")
    rd.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from fleetbench.bench.policy_io import render_run

    png = render_run(args.run, out=args.out, seed=args.seed)
    print(json.dumps({"png": png, "gif": str(Path(png).with_suffix(".gif"))}))
    return 0
