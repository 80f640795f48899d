"""``fleetbench energy``: GTernal telemetry, the energy predictor, the sim-to-real protocol."""

from __future__ import annotations

import sys

from .options import POSITIVE, out_file, seed_option


def add(sub, algos: list[str], scens: list[str]) -> None:
    en = sub.add_parser("energy", help="GTernal telemetry, the energy predictor, the sim-to-real protocol")
    esub = en.add_subparsers(dest="what", required=True, metavar="WHAT")
    t = esub.add_parser("telemetry", help="generate six-trial telemetry from the physical model (CSV)")
    t.add_argument("--out", type=out_file, default="telemetry.csv", help="CSV file to write")
    seed_option(t)
    t.add_argument("--robots", type=POSITIVE, default=8, help="robots")
    t.add_argument("--samples", type=POSITIVE, default=1000, help="samples per robot and trial (30 Hz)")
    tr = esub.add_parser("train", help="train the 7,041-parameter predictor")
    tr.add_argument("--telemetry", default=None, help="CSV to train on (default: generated with --seed)")
    tr.add_argument("--out", type=out_file, default="gternal_predictor.npz", help="weights file to write")
    seed_option(tr)
    tr.add_argument("--epochs", type=POSITIVE, default=40, help="training epochs")
    ev = esub.add_parser("eval", help="R^2 / MAE teacher-forced and autoregressive, latency")
    ev.add_argument("--weights", default=None, help="predictor weights (default: the shipped predictor)")
    ev.add_argument("--telemetry", default=None, help="evaluate on this CSV instead of fresh held-out sets")
    ev.add_argument("--protocol", action="store_true", help="also run leave-one-motion-pattern-out retraining")
    seed_option(ev)
    s2r = esub.add_parser("sim2real", help="battery from the physical model, mask from the predictor (Table 9 analogue)")
    s2r.add_argument("--scenario", default="navigation-n7", choices=scens, help="registered scenario")
    s2r.add_argument("--episodes", type=POSITIVE, default=10, help="episodes")
    seed_option(s2r)
    cal = esub.add_parser("calibrate", help="random and go-to-goal battery use per capacity (docs/energy.md 4)")
    cal.add_argument("--scenario", default="navigation-n7", choices=scens, help="registered scenario")
    cal.add_argument("--capacity", type=float, nargs="+", default=None,
                     help="capacity_J values to try (default: the scenario's own)")
    cal.add_argument("--episodes", type=POSITIVE, default=96, help="episodes per policy and capacity")
    seed_option(cal, 3)
    cal.add_argument("--drain", default="motion", choices=["motion", "total"], help="battery_drain (docs/energy.md 4)")
    cal.add_argument("--masks", action="store_true", help="add the mask table: random-policy depletions per mask mode")
    for q in (t, tr, ev, s2r, cal):
        q.set_defaults(func=run)


def run(args) -> int:
    from fleetbench import scenarios
    from fleetbench.bench import energy_cmd as ec

    if args.what == "telemetry":
        out = ec.cmd_telemetry(args.out, args.seed, args.robots, args.samples)
    elif args.what == "train":
        out = ec.cmd_train(args.telemetry, args.out, args.seed, args.epochs, echo=lambda s: print(s, file=sys.stderr))
    elif args.what == "eval":
        out = ec.cmd_eval(args.weights, args.telemetry, args.protocol, args.seed, echo=lambda s: print(s, file=sys.stderr))
    elif args.what == "calibrate":
        out = ec.cmd_calibrate(args.scenario, args.capacity or [scenarios.scenario_config(args.scenario, battery_drain=args.drain).capacity],
                               args.episodes, args.seed, masks=args.masks, battery_drain=args.drain)
    else:
        out = ec.cmd_sim2real(args.scenario, args.episodes, args.seed)
    print(ec.dumps(out))
    return 0
