"""The ``fleetbench`` command line. Subcommands come from the registries where they exist.

Bad input prints one line ``fleetbench: error: <field>: <rule>`` and exits with code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

# One BLAS thread: at these matrix sizes a second OpenBLAS thread costs more than it gives (on this
# 2-core machine its spinning halves the simulator's speed); set before numpy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _cmd_demo(args) -> int:
    from .demo import demo

    m = demo(args.scenario, args.seed, args.out)
    print(json.dumps(m, indent=2))
    return 0


def _cmd_bench_env(args) -> int:
    from .perf import bench_env

    bench_env(sizes=tuple(args.sizes), envs=tuple(args.envs), steps=args.steps, clarabel_steps=args.clarabel_steps,
              seed=args.seed, out=args.out)
    return 0


def _cmd_energy(args) -> int:
    import scenarios

    from . import energy_cmd as ec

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


def _cmd_train(args) -> int:
    from .trainer import resolve, train

    spec = resolve(args.algo, args.scenario, args.seed, _parse_overrides(args.set))
    out = args.out or f"runs/{args.algo}/{args.scenario}/seed{args.seed}"
    summary = train(spec, args.steps, out, device=args.device, progress=not args.quiet,
                    echo=lambda s: print(s, file=sys.stderr), stop_after=args.stop_after, wait=args.wait)
    print(json.dumps(summary, indent=2, default=float))
    return 0


def _cmd_eval(args) -> int:
    from .policy_io import eval_run

    print(json.dumps(eval_run(args.run, episodes=args.episodes, seed=args.seed, device=args.device), indent=2, default=float))
    return 0


def _cmd_render(args) -> int:
    from .policy_io import render_run

    print(render_run(args.run, out=args.out, seed=args.seed))
    return 0


def _cmd_export(args) -> int:
    from .export import export_policy

    print(json.dumps(export_policy(args.run, args.out, args.scenario), indent=2))
    return 0


def _cmd_testbed(args) -> int:
    from common import ConfigError

    from .export import testbed_run

    if args.episodes < 1:
        raise ConfigError(f"episodes: must be >= 1, got {args.episodes}")
    res = testbed_run(args.export_dir, seed=args.seed, episodes=args.episodes, official=args.official)
    for line in res.pop("testbed_output"):  # what the simulator itself printed (its debug output)
        print(line, file=sys.stderr)
    print(json.dumps(res))
    return 0


def _cmd_testbed_compare(args) -> int:
    from pathlib import Path

    from analysis.deploy import make_deploy_outputs

    from .deploy import deploy_compare, write_compare

    res = deploy_compare(args.runs, episodes=args.episodes, seed=args.seed, official=False if args.no_official else None,
                         echo=lambda s: print(s, file=sys.stderr))
    path = write_compare(res, args.out)
    files = make_deploy_outputs(res, Path(args.figures)) if args.figures else []
    print(json.dumps({"data": str(path), "files": files, "official": res["official"]}, indent=2))
    return 0


def _cmd_reproduce(args) -> int:
    from .reproduce import dumps, reproduce

    print(dumps(reproduce(args.profile, args.runs, args.out, backend=args.backend, workers=args.workers,
                          echo=lambda s: print(s, file=sys.stderr))))
    return 0


def _cmd_figures(args) -> int:
    from analysis import regenerate

    print(json.dumps(regenerate(args.runs, args.out, deploy=args.deploy, strict=args.strict), indent=2))
    return 0


def _cmd_bench_train(args) -> int:
    from .perf import bench_train

    bench_train(args.algo, args.scenario, args.updates, threads=args.threads, precisions=tuple(args.precision))
    return 0


def _cmd_list(args) -> int:
    import scenarios
    from algorithms import algorithm_config, algorithm_names

    from .trainer import TrainerConfig

    def line(name, cfg):
        print(f"  {name}: " + ", ".join(f"{f.name}={getattr(cfg, f.name)!r}" for f in dataclasses.fields(cfg)))

    print("algorithms (override with --set KEY=VALUE):")
    for name in algorithm_names():
        line(name, algorithm_config(name))
    print("scenarios (override with --set env.KEY=VALUE):")
    for name in scenarios.scenario_names():
        line(name, scenarios.scenario_config(name))
    print("trainer (override with --set train.KEY=VALUE):")
    line("train", TrainerConfig())
    return 0


def _parse_overrides(pairs: list[str]) -> dict:
    from scenarios import ConfigError

    out = {}
    for p in pairs or []:
        if "=" not in p:
            raise ConfigError(f"--set: expected KEY=VALUE, got {p!r}")
        k, v = p.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _cmd_check(args) -> int:
    from .conformance import check_algorithm, check_scenario

    if args.what == "algorithm":
        from algorithms import algorithm_entry

        algorithm_entry(args.name)  # unknown name -> one-line error
        checks = check_algorithm(args.name, args.scenario)
    else:
        import scenarios

        scenarios.scenario_config(args.name)
        checks = check_scenario(args.name)
    for c in checks:
        print(c.line())
    failed = sum(not c.ok for c in checks)
    print(f"{len(checks) - failed} passed, {failed} failed")
    return 1 if failed else 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleetbench", description="Safe, energy-aware multi-robot RL benchmark")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="scripted go-to-goal episode: metrics + trajectory PNG")
    d.add_argument("--scenario", default="navigation-n7")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default="demo_out")
    d.set_defaults(func=_cmd_demo)

    b = sub.add_parser("bench", help="performance benchmarks")
    bsub = b.add_subparsers(dest="what", required=True)
    be = bsub.add_parser("env", help="simulator env-steps/s, fast path vs one Clarabel solve per env per iteration")
    be.add_argument("--sizes", type=int, nargs="+", default=[4, 7, 14])
    be.add_argument("--envs", type=int, nargs="+", default=[1, 16, 64])
    be.add_argument("--steps", type=int, default=40, help="RL steps timed for the fast path (at E = 16)")
    be.add_argument("--clarabel-steps", type=int, default=3, help="RL steps timed for the Clarabel variant")
    be.add_argument("--seed", type=int, default=0)
    be.add_argument("--out", default=None, help="also write the rows as JSON here")
    be.set_defaults(func=_cmd_bench_env)
    bt = bsub.add_parser("train", help="end-to-end training throughput at the paper's configuration")
    bt.add_argument("--algo", default="sea-mappo")
    bt.add_argument("--scenario", default="navigation-n7")
    bt.add_argument("--updates", type=int, default=3)
    bt.add_argument("--threads", type=int, default=2)
    bt.add_argument("--precision", nargs="+", choices=("fp32", "bf16"), default=["fp32", "bf16"],
                    help="network precisions to time, in one run (ratios are against the first)")
    bt.set_defaults(func=_cmd_bench_train)

    en = sub.add_parser("energy", help="GTernal telemetry, the energy predictor, the sim-to-real protocol")
    esub = en.add_subparsers(dest="what", required=True)
    t = esub.add_parser("telemetry", help="generate six-trial telemetry from the physical model (CSV)")
    t.add_argument("--out", default="telemetry.csv")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--robots", type=int, default=8)
    t.add_argument("--samples", type=int, default=1000, help="samples per robot and trial (30 Hz)")
    tr = esub.add_parser("train", help="train the 7,041-parameter predictor")
    tr.add_argument("--telemetry", default=None, help="CSV to train on (default: generated with --seed)")
    tr.add_argument("--out", default="gternal_predictor.npz")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--epochs", type=int, default=40)
    ev = esub.add_parser("eval", help="R^2 / MAE teacher-forced and autoregressive, latency")
    ev.add_argument("--weights", default=None, help="default: the shipped predictor")
    ev.add_argument("--telemetry", default=None, help="evaluate on this CSV instead of fresh held-out sets")
    ev.add_argument("--protocol", action="store_true", help="also run leave-one-motion-pattern-out retraining")
    ev.add_argument("--seed", type=int, default=0)
    s2r = esub.add_parser("sim2real", help="battery from the physical model, mask from the predictor (Table 9 analogue)")
    s2r.add_argument("--scenario", default="navigation-n7")
    s2r.add_argument("--episodes", type=int, default=10)
    s2r.add_argument("--seed", type=int, default=0)
    cal = esub.add_parser("calibrate", help="random and go-to-goal battery use per capacity (docs/energy.md 4)")
    cal.add_argument("--scenario", default="navigation-n7")
    cal.add_argument("--capacity", type=float, nargs="+", default=None,
                     help="capacity_J values to try (default: the scenario's own)")
    cal.add_argument("--episodes", type=int, default=96)
    cal.add_argument("--seed", type=int, default=3)
    cal.add_argument("--drain", default="motion", choices=["motion", "total"], help="battery_drain (docs/energy.md 4)")
    cal.add_argument("--masks", action="store_true", help="add the mask table: random-policy depletions per mask mode")
    for q in (t, tr, ev, s2r, cal):
        q.set_defaults(func=_cmd_energy)

    tr = sub.add_parser("train", help="train an algorithm on a scenario (re-running resumes)")
    tr.add_argument("--algo", required=True)
    tr.add_argument("--scenario", required=True)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--steps", type=int, required=True, help="environment steps (each env step = all N robots)")
    tr.add_argument("--out", default=None, help="run directory (default runs/ALGO/SCENARIO/seedS)")
    tr.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override: algorithm field, env.FIELD (scenario) or train.FIELD (trainer)")
    tr.add_argument("--device", default="cpu")
    tr.add_argument("--quiet", action="store_true")
    tr.add_argument("--stop-after", type=int, default=None, metavar="UPDATES",
                    help="end this invocation after UPDATES updates (checkpointed); rerun to continue")
    tr.add_argument("--wait", action="store_true",
                    help="if another process owns the run directory, wait for it instead of failing")
    tr.set_defaults(func=_cmd_train)

    ev = sub.add_parser("eval", help="greedy evaluation of a run's checkpoint")
    ev.add_argument("--run", required=True)
    ev.add_argument("--episodes", type=int, default=64)
    ev.add_argument("--seed", type=int, default=12345)
    ev.add_argument("--device", default="cpu")
    ev.set_defaults(func=_cmd_eval)

    rd = sub.add_parser("render", help="an episode of a run's policy: trajectories and batteries (PNG)")
    rd.add_argument("--run", required=True)
    rd.add_argument("--out", default=None)
    rd.add_argument("--seed", type=int, default=0)
    rd.set_defaults(func=_cmd_render)

    ex = sub.add_parser("export", help="a trained policy as a Robotarium testbed submission (main.py + policy.npz)")
    ex.add_argument("--run", required=True, help="run directory, or pretrained:SCENARIO for a shipped policy")
    ex.add_argument("--out", required=True)
    ex.add_argument("--scenario", default=None, help="refuse the export if the run's fleet size differs")
    ex.set_defaults(func=_cmd_export)

    tb = sub.add_parser("testbed", help="run an export's unchanged main.py on a classic Robotarium simulator")
    tbsub = tb.add_subparsers(dest="what", required=True)
    tbr = tbsub.add_parser("run", help="fleetbench's simulator through the rps shim, or --official")
    tbr.add_argument("export_dir")
    tbr.add_argument("--seed", type=int, default=0)
    tbr.add_argument("--episodes", type=int, default=1)
    tbr.add_argument("--official", action="store_true",
                     help="use the installed official simulator (robotarium-python-simulator) instead of the shim")
    tbr.set_defaults(func=_cmd_testbed)
    from .deploy import DEFAULT_RUNS

    tbc = tbsub.add_parser("compare", help="policies in fleetbench's simulator, on the shim and on the official "
                           "simulator, side by side (the Figure 8 / Table 9 analogues)")
    tbc.add_argument("--runs", nargs="+", default=list(DEFAULT_RUNS), help="runs or pretrained:SCENARIO (default: %(default)s)")
    tbc.add_argument("--episodes", type=int, default=10, help="episodes per run and simulator (default: %(default)s)")
    tbc.add_argument("--seed", type=int, default=0)
    tbc.add_argument("--out", default="results/deploy.json", help="the data file (default: %(default)s)")
    tbc.add_argument("--figures", default="paper_figures", help="write fig8/table9 here too ('' for none; default: %(default)s)")
    tbc.add_argument("--no-official", action="store_true", help="skip the official simulator even where it is installed")
    tbc.set_defaults(func=_cmd_testbed_compare)

    rp = sub.add_parser("reproduce", help="run a profile's matrix and regenerate every table, figure and REPORT.md")
    rp.add_argument("--profile", default="quick", help="smoke | quick | paper")
    rp.add_argument("--runs", default=None, help="run directories (default runs/PROFILE)")
    rp.add_argument("--out", default="paper_figures")
    rp.add_argument("--backend", default="process", choices=["process", "ray"])
    rp.add_argument("--workers", type=int, default=None)
    rp.set_defaults(func=_cmd_reproduce)

    fg = sub.add_parser("figures", help="regenerate tables, figures and REPORT.md from existing runs only")
    fg.add_argument("--runs", required=True)
    fg.add_argument("--out", default="paper_figures")
    fg.add_argument("--strict", action="store_true", help="refuse (exit 2) if any run directory cannot be read, "
                    "instead of warning and listing it in REPORT.md")
    fg.add_argument("--deploy", default="results/deploy.json",
                    help="deployment data from `testbed compare` for the Figure 8 / Table 9 analogues, where it exists")
    fg.set_defaults(func=_cmd_figures)

    ck = sub.add_parser("check", help="the conformance kit: does a registered plugin keep the contracts?")
    cksub = ck.add_subparsers(dest="what", required=True)
    cka = cksub.add_parser("algorithm", help="the algorithm interface (algorithms/base.py) on a scenario")
    cka.add_argument("name", help="registered algorithm (fleetbench list)")
    cka.add_argument("--scenario", default="navigation-n4", help="scenario to check it on (default: %(default)s)")
    cks = cksub.add_parser("scenario", help="the scenario contract (scenarios/base.py)")
    cks.add_argument("name", help="registered scenario (fleetbench list)")
    for q in (cka, cks):
        q.set_defaults(func=_cmd_check)

    ls = sub.add_parser("list", help="registered scenarios (and algorithms) with their config fields")
    ls.set_defaults(func=_cmd_list)
    return p


def main(argv: list[str] | None = None) -> int:
    from scenarios import ConfigError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:  # includes TelemetryError
        print(f"fleetbench: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
