"""The ``fleetbench`` command line. Subcommands come from the registries where they exist.

Bad input prints one line ``fleetbench: error: <field>: <rule>`` and exits with code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys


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


def _cmd_list(args) -> int:
    import scenarios

    print("scenarios:")
    for name in scenarios.scenario_names():
        cfg = scenarios.scenario_config(name)
        fields = ", ".join(f"{f.name}={getattr(cfg, f.name)!r}" for f in dataclasses.fields(cfg))
        print(f"  {name}: {fields}")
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

    ls = sub.add_parser("list", help="registered scenarios (and algorithms) with their config fields")
    ls.set_defaults(func=_cmd_list)
    return p


def main(argv: list[str] | None = None) -> int:
    from scenarios import ConfigError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"fleetbench: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
