"""``fleetbench audit``: the reward-hacking audit: scripted strategies under every algorithm's own
return accounting (and, with ``--objective``, under a tuning objective; with ``--lambda``, a
Lagrangian arm at frozen multipliers)."""

from __future__ import annotations

from .options import POSITIVE, parse_overrides


def add(sub, algos: list[str], scens: list[str]) -> None:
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
    au.add_argument("--objective", default=None, choices=("a2", "constrained"),
                    help="score the strategies by this tuning objective instead (bench/objectives.py)")
    au.add_argument("--lambda", dest="lambdas", type=float, action="append", default=None, metavar="LAMBDA",
                    help="also audit each Lagrangian arm with its multiplier frozen at 0, at the break-even value "
                         "and at LAMBDA (repeatable: the largest its runs reached, say)")
    au.add_argument("--out", default=None, help="also write the table (Markdown) to this file")
    au.set_defaults(func=run)


def run(args) -> int:
    from fleetbench.common import atomic_write_text

    from fleetbench.bench.audit import audit, format_table

    if args.objective:
        from fleetbench.bench.audit import format_objective_audit, objective_audit

        obj = objective_audit(args.scenario, args.objective, episodes=args.episodes, seed=args.seed,
                              overrides=parse_overrides(args.set), strategies=args.strategy or None)
        table = (f"Tuning-objective audit of {args.scenario} ({args.objective}), {args.episodes} layouts (seed "
                 f"{args.seed}); bold = the intended strategy.\n\n" + format_objective_audit(obj) + "\n")
        print(table, end="")
        if args.out:
            atomic_write_text(args.out, table)
        return 0 if obj.ok else 1
    res = audit(args.scenario, args.algo or None, args.strategy or None, episodes=args.episodes, seed=args.seed,
                overrides=parse_overrides(args.set))
    table = (f"Reward audit of {args.scenario}: mean discounted return per robot, {args.episodes} layouts "
             f"(seed {args.seed}); bold = best for that algorithm. Goal completion and depletion are those "
             f"of the first algorithm's scenario options.\n\n" + format_table(res) + "\n")
    ok = res.ok
    if args.lambdas is not None:
        from fleetbench.algorithms import algorithm_config
        from fleetbench.bench.audit import format_lambda_audit, lambda_audit

        for name in res.algorithms:
            if algorithm_config(name).traits().constraint == "lagrangian":
                rows = lambda_audit(args.scenario, name, tuple(args.lambdas), episodes=args.episodes, seed=args.seed,
                                    overrides=parse_overrides(args.set))
                table += "\n" + format_lambda_audit(name, rows) + "\n"
                ok = ok and all(r["intended_wins"] for r in rows)
    print(table, end="")
    if args.out:
        atomic_write_text(args.out, table)
    return 0 if ok else 1
