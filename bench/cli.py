"""The ``fleetbench`` command line. Subcommands come from the registries where they exist.

Bad input prints one line ``fleetbench: error: <field>: <rule>`` and exits with code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

# One BLAS thread: at these matrix sizes a second OpenBLAS thread costs more than it gives (on this
# 2-core machine its spinning halves the simulator's speed); set before numpy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# Torch's OpenMP threads sleep when idle instead of spinning: on a core shared with another busy
# process a spinning thread steals the time the other threads wait for (docs/performance.md,
# "Threads"); set before torch is first imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def _cmd_demo(args) -> int:
    from .demo import demo

    m = demo(args.scenario, args.seed, args.out)
    print(json.dumps(m, indent=2))
    return 0


def _cmd_bench_collisions(args) -> int:
    from .perf import bench_collisions

    over = {k.removeprefix("env."): v for k, v in _parse_overrides(args.set).items()}
    res = bench_collisions(n=args.n, env_steps=args.env_steps, num_envs=args.envs, seed=args.seed, **over)
    return 0 if res["collisions"] == 0 else 1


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

    spec = resolve(args.algo, args.scenario, args.seed, _parse_overrides(args.set), device=args.device)
    out = args.out or f"runs/{args.algo}/{args.scenario}/seed{args.seed}"
    summary = train(spec, args.steps, out, device=args.device, progress=not args.quiet,
                    echo=lambda s: print(s, file=sys.stderr), stop_after=args.stop_after, wait=args.wait)
    print(json.dumps(summary, indent=2, default=float))
    return 0


def _cmd_eval(args) -> int:
    from .policy_io import eval_run

    res = eval_run(args.run, episodes=args.episodes, seed=args.seed, device=args.device, out=args.out)
    print(f"fleetbench: wrote {res['written']} (per-episode metrics and their spread)", file=sys.stderr)
    print(json.dumps(res, indent=2, default=float))
    return 0


def _cmd_advantages(args) -> int:
    from .advantages import advantage_bands

    print(json.dumps(advantage_bands(args.run, device=args.device), indent=2))
    return 0


def _cmd_render(args) -> int:
    from pathlib import Path

    from .policy_io import render_run

    png = render_run(args.run, out=args.out, seed=args.seed)
    print(json.dumps({"png": png, "gif": str(Path(png).with_suffix(".gif"))}))
    return 0


def _cmd_export(args) -> int:
    from .export import export_policy

    print(json.dumps(export_policy(args.run, args.out, args.scenario, force=args.force), indent=2))
    return 0


def _cmd_testbed(args) -> int:
    from .export import testbed_run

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
    from .reproduce import dumps, plan, profile, reproduce

    if args.plan:
        print(dumps(plan(profile(args.profile), args.runs)))
        return 0
    print(dumps(reproduce(args.profile, args.runs, args.out, backend=args.backend, workers=args.workers,
                          echo=lambda s: print(s, file=sys.stderr))))
    return 0


def _cmd_sweep(args) -> int:
    from .sweep import parse_grid, plan, sweep

    p = plan(args.algo, args.scenario, parse_grid(args.grid), args.seeds, args.steps, _parse_overrides(args.set))
    runs = args.runs or Path("runs") / f"sweep-{args.algo}-{args.scenario}"
    res = sweep(p, runs, backend=args.backend, workers=args.workers, out=args.out,
                echo=lambda s: print(s, file=sys.stderr))
    res.pop("points", None)
    print(json.dumps(res, indent=2))
    return 0


def _parse_space(pairs: list[str]) -> dict | None:
    from common import ConfigError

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


def _cmd_tune(args) -> int:
    from .studies import tune

    runs = args.runs or Path("runs") / "tune" / f"{args.algo}-{args.scenario}"
    res = tune(Path(runs), args.algo, args.scenario, args.trials, args.steps, _parse_overrides(args.set),
               seed=args.seed, space=_parse_space(args.space), echo=lambda s: print(s, file=sys.stderr),
               confirm_seeds=args.confirm_seeds, confirm_top=args.confirm_top)
    res.pop("all", None)
    print(json.dumps(res, indent=2))
    return 0


def _cmd_figures(args) -> int:
    from .reproduce import PROFILES, default_dirs, figures_for

    # A profile's own runs folder gets that profile's name and figures folder (so this writes what
    # `reproduce --profile P` writes: for `standard`, paper_figures/); anything else gets its own.
    here = Path(args.runs).resolve()
    prof = next((p for p in PROFILES.values() if default_dirs(p)[0].resolve() == here), None)
    out = args.out or (default_dirs(prof)[1] if prof else Path(args.runs) / "figures")
    print(json.dumps(figures_for(prof, args.runs, out, deploy=args.deploy, strict=args.strict,
                                 finished_only=args.finished_only), indent=2))
    return 0


def _cmd_phases(args) -> int:
    from analysis.runs import read_runs
    from analysis.tables import phase_table

    from common import ConfigError, atomic_write_text

    runs = read_runs(args.runs, strict=args.strict)
    if not runs:
        raise ConfigError(f"runs: no run directories under {args.runs}")
    text = phase_table(runs).markdown()
    print(text, end="")
    if args.out:
        atomic_write_text(args.out, text)
    return 0


def _cmd_bench_train(args) -> int:
    from .perf import bench_train

    bench_train(args.algo, args.scenario, args.updates, threads=args.threads, precisions=tuple(args.precision),
                eval_period=args.eval_period)
    return 0


def _cmd_bench_parity(args) -> int:
    from .perf import bench_parity

    bench_parity(args.steps, tuple(args.seeds), args.runs, args.out, args.workers)
    return 0


def _cmd_list(args) -> int:
    import scenarios
    from algorithms import algorithm_config, algorithm_names

    from .config import TrainerConfig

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
    from common.hardware import resolve_precision

    print(f"precision='auto' resolves to {resolve_precision('auto', 'cpu')!r} on this machine's CPU"
          + (f", {resolve_precision('auto', 'cuda')!r} with --device cuda" if _cuda_available() else "")
          + " (a run records the resolved value)")
    return 0


def _cuda_available() -> bool:
    if not (os.path.exists("/proc/driver/nvidia") or os.path.exists("/dev/nvidia0")):
        return False  # no NVIDIA driver: no need to import torch (about a second) to know
    import torch

    return torch.cuda.is_available()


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


def _cmd_audit(args) -> int:
    from common import atomic_write_text

    from .audit import audit, format_table

    res = audit(args.scenario, args.algo or None, args.strategy or None, episodes=args.episodes, seed=args.seed,
                overrides=_parse_overrides(args.set))
    table = (f"Reward audit of {args.scenario}: mean discounted return per robot, {args.episodes} layouts "
             f"(seed {args.seed}); bold = best for that algorithm. Goal completion and depletion are those "
             f"of the first algorithm's scenario options.\n\n" + format_table(res) + "\n")
    print(table, end="")
    if args.out:
        atomic_write_text(args.out, table)
    return 0 if res.ok else 1


class _Help(argparse.HelpFormatter):
    """Every help line shows its default (where there is one to show)."""

    def _get_help_string(self, action):
        h = action.help or ""
        d = action.default
        if "%(default)" in h or action.required or d is None or d is False or d == [] or d is argparse.SUPPRESS:
            return h
        return h + " (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """Defaults shown in every help line; a usage error is the one-line error, exit 2."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"fleetbench: error: {message}\n")


def _int(rule: str, lo: int):
    """An argparse type: an integer >= lo (the message names the rule; argparse names the flag)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer {rule}, got {text!r}") from None
        if value < lo:
            raise argparse.ArgumentTypeError(f"must be {rule}, got {value}")
        return value

    parse.__name__ = f"int {rule}"
    return parse


POSITIVE, NONNEG = _int(">= 1", 1), _int(">= 0", 0)


def _out_dir(text: str) -> str:
    """An output folder: new, or an existing directory (never a file)."""
    if os.path.exists(text) and not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text} exists and is not a directory")
    return text


def _out_file(text: str) -> str:
    if os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text} is a directory, not a file")
    return text


def _device(text: str) -> str:
    if text == "cpu":
        return text
    if text == "cuda" or text.startswith("cuda:"):
        import torch

        if not torch.cuda.is_available():
            raise argparse.ArgumentTypeError(f"{text} requested but torch sees no CUDA device")
        return text
    raise argparse.ArgumentTypeError(f"must be 'cpu', 'cuda' or 'cuda:N', got {text!r}")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fleetbench")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    import scenarios
    from algorithms import algorithm_names

    from .deploy import DEFAULT_RUNS
    from .reproduce import PROFILES

    algos, scens = algorithm_names(), scenarios.scenario_names()
    p = _Parser(prog="fleetbench", description="Safe, energy-aware multi-robot RL benchmark (docs/ and README.md).")
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def seed(q, default=0, what="random seed"):
        q.add_argument("--seed", type=NONNEG, default=default, help=what)

    def device(q):
        q.add_argument("--device", type=_device, default="cpu", help="torch device: cpu, cuda or cuda:N")

    d = sub.add_parser("demo", help="an episode of the scenario's scripted policy: metrics + trajectory PNG")
    d.add_argument("--scenario", default="navigation-n7", choices=scens, help="registered scenario")
    seed(d)
    d.add_argument("--out", type=_out_dir, default="demo_out", help="output folder")
    d.set_defaults(func=_cmd_demo)

    b = sub.add_parser("bench", help="performance benchmarks")
    bsub = b.add_subparsers(dest="what", required=True, metavar="WHAT")
    be = bsub.add_parser("env", help="simulator env-steps/s, fast path vs one Clarabel solve per env per iteration")
    be.add_argument("--sizes", type=POSITIVE, nargs="+", default=[4, 7, 14], help="fleet sizes N")
    be.add_argument("--envs", type=POSITIVE, nargs="+", default=[1, 16, 64], help="batch sizes E")
    be.add_argument("--steps", type=POSITIVE, default=40, help="RL steps timed for the fast path (at E = 16)")
    be.add_argument("--clarabel-steps", type=POSITIVE, default=3, help="RL steps timed for the Clarabel variant")
    seed(be)
    be.add_argument("--out", type=_out_file, default=None, help="also write the rows as JSON here")
    be.set_defaults(func=_cmd_bench_env)
    bc = bsub.add_parser("collisions", help="random filtered actions: collisions by the physical rule (centres "
                         "< 0.11 m) and depletions over many env-steps")
    bc.add_argument("--n", type=POSITIVE, default=14, help="fleet size (navigation-nN)")
    bc.add_argument("--env-steps", type=POSITIVE, default=1_000_000, help="env-steps in all")
    bc.add_argument("--envs", type=POSITIVE, default=64, help="batched environments")
    bc.add_argument("--seed", type=int, default=0, help="seed")
    bc.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario overrides, e.g. certificate=classic")
    bc.set_defaults(func=_cmd_bench_collisions)
    bt = bsub.add_parser("train", help="end-to-end training throughput at the paper's configuration")
    bt.add_argument("--algo", default="sea-mappo", choices=algos, help="registered algorithm")
    bt.add_argument("--scenario", default="navigation-n7", choices=scens, help="registered scenario")
    bt.add_argument("--updates", type=POSITIVE, default=4, help="timed PPO updates per precision (after a warm-up one)")
    bt.add_argument("--eval-period", type=POSITIVE, default=2,
                    help="evaluate and checkpoint every this many updates (a long run's 1%% cadence)")
    bt.add_argument("--threads", type=POSITIVE, default=2, help="torch threads")
    bt.add_argument("--precision", nargs="+", choices=("fp32", "bf16"), default=["fp32", "bf16"],
                    help="network precisions to time, in one run (ratios are against the first)")
    bt.set_defaults(func=_cmd_bench_train)
    bp = bsub.add_parser("parity", help="bf16 vs float32 learning parity: MAPPO and SEA-MAPPO, seeds x precisions")
    bp.add_argument("--steps", type=POSITIVE, default=51_200, help="env steps per run")
    bp.add_argument("--seeds", type=NONNEG, nargs="+", default=[0, 1, 2], help="seeds per arm and precision")
    bp.add_argument("--runs", type=_out_dir, default="results/parity", help="run directories (resumable)")
    bp.add_argument("--out", type=_out_dir, default="paper_figures", help="where the table and figure go")
    bp.add_argument("--workers", type=POSITIVE, default=None, help="parallel runs (default: one per core)")
    bp.set_defaults(func=_cmd_bench_parity)

    en = sub.add_parser("energy", help="GTernal telemetry, the energy predictor, the sim-to-real protocol")
    esub = en.add_subparsers(dest="what", required=True, metavar="WHAT")
    t = esub.add_parser("telemetry", help="generate six-trial telemetry from the physical model (CSV)")
    t.add_argument("--out", type=_out_file, default="telemetry.csv", help="CSV file to write")
    seed(t)
    t.add_argument("--robots", type=POSITIVE, default=8, help="robots")
    t.add_argument("--samples", type=POSITIVE, default=1000, help="samples per robot and trial (30 Hz)")
    tr = esub.add_parser("train", help="train the 7,041-parameter predictor")
    tr.add_argument("--telemetry", default=None, help="CSV to train on (default: generated with --seed)")
    tr.add_argument("--out", type=_out_file, default="gternal_predictor.npz", help="weights file to write")
    seed(tr)
    tr.add_argument("--epochs", type=POSITIVE, default=40, help="training epochs")
    ev = esub.add_parser("eval", help="R^2 / MAE teacher-forced and autoregressive, latency")
    ev.add_argument("--weights", default=None, help="predictor weights (default: the shipped predictor)")
    ev.add_argument("--telemetry", default=None, help="evaluate on this CSV instead of fresh held-out sets")
    ev.add_argument("--protocol", action="store_true", help="also run leave-one-motion-pattern-out retraining")
    seed(ev)
    s2r = esub.add_parser("sim2real", help="battery from the physical model, mask from the predictor (Table 9 analogue)")
    s2r.add_argument("--scenario", default="navigation-n7", choices=scens, help="registered scenario")
    s2r.add_argument("--episodes", type=POSITIVE, default=10, help="episodes")
    seed(s2r)
    cal = esub.add_parser("calibrate", help="random and go-to-goal battery use per capacity (docs/energy.md 4)")
    cal.add_argument("--scenario", default="navigation-n7", choices=scens, help="registered scenario")
    cal.add_argument("--capacity", type=float, nargs="+", default=None,
                     help="capacity_J values to try (default: the scenario's own)")
    cal.add_argument("--episodes", type=POSITIVE, default=96, help="episodes per policy and capacity")
    seed(cal, 3)
    cal.add_argument("--drain", default="motion", choices=["motion", "total"], help="battery_drain (docs/energy.md 4)")
    cal.add_argument("--masks", action="store_true", help="add the mask table: random-policy depletions per mask mode")
    for q in (t, tr, ev, s2r, cal):
        q.set_defaults(func=_cmd_energy)

    tr = sub.add_parser("train", help="train an algorithm on a scenario (re-running resumes)")
    tr.add_argument("--algo", required=True, choices=algos, help="registered algorithm")
    tr.add_argument("--scenario", required=True, choices=scens, help="registered scenario")
    seed(tr)
    tr.add_argument("--steps", type=POSITIVE, required=True,
                    help="environment steps (each env step = all N robots); rounded up to whole updates")
    tr.add_argument("--out", type=_out_dir, default=None, help="run directory (default runs/ALGO/SCENARIO/seedS)")
    tr.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override: algorithm field, env.FIELD (scenario) or train.FIELD (trainer); see `fleetbench list`")
    device(tr)
    tr.add_argument("--quiet", action="store_true", help="no progress display")
    tr.add_argument("--stop-after", type=POSITIVE, default=None, metavar="UPDATES",
                    help="end this invocation after UPDATES updates (checkpointed); rerun to continue")
    tr.add_argument("--wait", action="store_true",
                    help="if another process owns the run directory, wait for it instead of failing")
    tr.set_defaults(func=_cmd_train)

    ev = sub.add_parser("eval", help="greedy evaluation of a run's checkpoint")
    ev.add_argument("--run", required=True, help="run directory, or pretrained:SCENARIO for a shipped policy")
    ev.add_argument("--episodes", type=POSITIVE, default=64, help="evaluation episodes (one env each)")
    seed(ev, 12345, "seed of the evaluation episodes")
    device(ev)
    ev.add_argument("--out", type=_out_file, default=None,
                    help="JSON with per-episode metrics and spread (default: RUN/eval.json, or eval_SCENARIO.json here for a shipped policy)")
    ev.set_defaults(func=_cmd_eval)
    adv = sub.add_parser("advantages", help="a constrained run's advantages by battery margin and action "
                                            "(does its cost signal reach the policy?)")
    adv.add_argument("--run", required=True, help="run directory of a Lagrangian arm (with its checkpoints)")
    device(adv)
    adv.set_defaults(func=_cmd_advantages)

    rd = sub.add_parser("render", help="an episode of a run's policy: trajectories and batteries (PNG) and an animation (GIF)")
    rd.add_argument("--run", required=True, help="run directory, or pretrained:SCENARIO for a shipped policy")
    rd.add_argument("--out", type=_out_file, default=None, help="PNG to write (default: in the run directory)")
    seed(rd, 0, "seed of the episode")
    rd.set_defaults(func=_cmd_render)

    ex = sub.add_parser("export", help="a trained policy as a Robotarium testbed submission (main.py + policy.npz)")
    ex.add_argument("--run", required=True, help="run directory, or pretrained:SCENARIO for a shipped policy")
    ex.add_argument("--out", required=True, help="new or empty folder, or a previous export (docs/deploy.md)")
    ex.add_argument("--scenario", default=None, choices=scens, help="refuse the export if the run's fleet size differs")
    ex.add_argument("--force", action="store_true", help="replace a main.py edited since the last export")
    ex.set_defaults(func=_cmd_export)

    tb = sub.add_parser("testbed", help="run an export's unchanged main.py on a classic Robotarium simulator")
    tbsub = tb.add_subparsers(dest="what", required=True, metavar="WHAT")
    tbr = tbsub.add_parser("run", help="fleetbench's simulator through the rps shim, or --official")
    tbr.add_argument("export_dir", help="a folder written by `fleetbench export`")
    seed(tbr, 0, "FLEETBENCH_SEED: the layouts of the episodes")
    tbr.add_argument("--episodes", type=POSITIVE, default=1, help="FLEETBENCH_EPISODES")
    tbr.add_argument("--official", action="store_true",
                     help="use the installed official simulator (robotarium-python-simulator) instead of the shim")
    tbr.set_defaults(func=_cmd_testbed)
    tbc = tbsub.add_parser("compare", help="policies in fleetbench's simulator, on the shim and on the official "
                           "simulator, side by side (the Figure 8 / Table 9 analogues)")
    tbc.add_argument("--runs", nargs="+", default=list(DEFAULT_RUNS), help="runs or pretrained:SCENARIO")
    tbc.add_argument("--episodes", type=POSITIVE, default=10, help="episodes per run and simulator")
    seed(tbc, 0, "seed of the layouts")
    tbc.add_argument("--out", type=_out_file, default="results/deploy.json", help="the data file")
    tbc.add_argument("--figures", default="paper_figures", help="write fig8/table9 here too ('' for none)")
    tbc.add_argument("--no-official", action="store_true", help="skip the official simulator even where it is installed")
    tbc.set_defaults(func=_cmd_testbed_compare)

    rp = sub.add_parser("reproduce", help="run a profile's matrix and regenerate every table, figure and REPORT.md")
    rp.add_argument("--profile", default="quick", choices=list(PROFILES), help="budget profile (docs/reproduction.md)")
    rp.add_argument("--runs", type=_out_dir, default=None,
                    help="run directories (default runs/PROFILE; standard: results/standard, the v1 answer; answer: "
                         "results/answer, the v2 answer)")
    rp.add_argument("--out", type=_out_dir, default=None,
                    help="tables, figures and REPORT.md (default runs/PROFILE/figures; standard: paper_figures; answer: "
                         "paper_figures/answer)")
    rp.add_argument("--backend", default="process", choices=["process", "ray"], help="where the runs train")
    rp.add_argument("--workers", type=POSITIVE, default=None, help="parallel runs (default: the CPU count)")
    rp.add_argument("--plan", action="store_true",
                    help="train nothing: print every job's status (done / partial / new) under --runs, counted, and "
                         "the runs waiting for a pick (a role the main runs fill)")
    rp.set_defaults(func=_cmd_reproduce)

    sw = sub.add_parser("sweep", help="a grid of settings x seeds for one algorithm and scenario, through the matrix, "
                        "with a sensitivity figure and table (docs/plugins.md)")
    sw.add_argument("--algo", required=True, choices=algos, help="registered algorithm")
    sw.add_argument("--scenario", default="navigation-n7", choices=scens, help="registered scenario")
    sw.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                    help="a swept setting (repeatable; the grid is their cross product): an algorithm field, env.FIELD, "
                         "train.FIELD, or scenario=NAME1,NAME2 for fleet sizes (the scaling figure)")
    sw.add_argument("--seeds", type=NONNEG, nargs="+", default=[0, 1], help="seeds per grid point")
    sw.add_argument("--steps", type=POSITIVE, required=True, help="environment steps per run")
    sw.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="settings shared by every run")
    sw.add_argument("--runs", type=_out_dir, default=None, help="the sweep's own folder (default runs/sweep-ALGO-SCENARIO)")
    sw.add_argument("--out", type=_out_dir, default=None, help="figure and table (default RUNS/figures)")
    sw.add_argument("--backend", default="process", choices=["process", "ray"], help="where the runs train")
    sw.add_argument("--workers", type=POSITIVE, default=None, help="parallel runs (default: the CPU count)")
    sw.set_defaults(func=_cmd_sweep)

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
    tu.add_argument("--runs", type=_out_dir, default=None, help="the study's folder (default runs/tune/ALGO-SCENARIO)")
    tu.add_argument("--confirm-seeds", type=NONNEG, default=2,
                    help="retrain the best trials and the untuned setting on this many further seeds; the best "
                         "mean wins (0: no confirmation)")
    tu.add_argument("--confirm-top", type=POSITIVE, default=2, help="how many of the best trials to confirm")
    tu.set_defaults(func=_cmd_tune)

    fg = sub.add_parser("figures", help="regenerate tables, figures and REPORT.md from existing runs only")
    fg.add_argument("--runs", required=True, help="folder of run directories")
    fg.add_argument("--out", type=_out_dir, default=None,
                    help="tables, figures and REPORT.md (default: a profile's own folder when RUNS is its runs "
                         "folder: paper_figures for results/standard, paper_figures/answer for results/answer; "
                         "RUNS/figures otherwise)")
    fg.add_argument("--strict", action="store_true", help="refuse (exit 2) if any run directory cannot be read, "
                    "instead of warning and listing it in REPORT.md")
    fg.add_argument("--finished-only", action="store_true",
                    help="only runs with DONE: what a fresh clone holds while a matrix still trains here")
    fg.add_argument("--deploy", default="results/deploy.json",
                    help="deployment data from `testbed compare` for the Figure 8 / Table 9 analogues, where it exists")
    fg.set_defaults(func=_cmd_figures)

    ph = sub.add_parser("phases", help="training by phase from run directories: goal completion and depletions "
                        "per robot-episode in the first quarter, last half and last quarter, and the final eval")
    ph.add_argument("--runs", required=True, help="folder of run directories")
    ph.add_argument("--out", default=None, help="also write the Markdown table to this file")
    ph.add_argument("--strict", action="store_true", help="fail on any unreadable run directory")
    ph.set_defaults(func=_cmd_phases)

    ck = sub.add_parser("check", help="the conformance kit: does a registered plugin keep the contracts?")
    cksub = ck.add_subparsers(dest="what", required=True, metavar="WHAT")
    cka = cksub.add_parser("algorithm", help="the algorithm interface (algorithms/base.py) on a scenario")
    cka.add_argument("name", choices=algos, help="registered algorithm")
    cka.add_argument("--scenario", default="navigation-n4", choices=scens, help="scenario to check it on")
    cks = cksub.add_parser("scenario", help="the scenario contract (scenarios/base.py)")
    cks.add_argument("name", choices=scens, help="registered scenario")
    for q in (cka, cks):
        q.set_defaults(func=_cmd_check)

    au = sub.add_parser("audit", help="reward-hacking audit: scripted strategies under every algorithm's own "
                        "return accounting; exits 1 if any strategy beats the intended one")
    au.add_argument("--scenario", default="navigation-n7", help="registered scenario")
    au.add_argument("--algo", action="append", default=[], metavar="NAME",
                    help="an algorithm to audit (repeatable; default: every registered one)")
    au.add_argument("--strategy", action="append", default=[], metavar="NAME",
                    help="a strategy (repeatable; default: all; the intended go-to-goal is always included)")
    au.add_argument("--episodes", type=POSITIVE, default=16, help="layouts (one episode each) per strategy")
    au.add_argument("--seed", type=int, default=0, help="seed of the layouts")
    au.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="settings for every algorithm: env.X (scenario) or algorithm fields")
    au.add_argument("--out", default=None, help="also write the table (Markdown) to this file")
    au.set_defaults(func=_cmd_audit)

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
    except OSError as exc:
        import errno

        if exc.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES):
            raise
        # results go to a temporary file renamed into place, logs are appended: what was there before is intact
        where = f" writing {exc.filename}" if exc.filename else ""
        print(f"fleetbench: error: {exc.strerror}{where}; what was written before is intact", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
