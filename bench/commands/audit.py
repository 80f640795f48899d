"""``fleetbench audit``: reward-hacking audit: scripted strategies under every algorithm's own ."""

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
    au.add_argument("--out", default=None, help="also write the table (Markdown) to this file")
    au.set_defaults(func=run)


def run(args) -> int:
    from fleetbench.common import atomic_write_text

    from fleetbench.bench.audit import audit, format_table

    res = audit(args.scenario, args.algo or None, args.strategy or None, episodes=args.episodes, seed=args.seed,
                overrides=parse_overrides(args.set))
    table = (f"Reward audit of {args.scenario}: mean discounted return per robot, {args.episodes} layouts "
             f"(seed {args.seed}); bold = best for that algorithm. Goal completion and depletion are those "
             f"of the first algorithm's scenario options.\n\n" + format_table(res) + "\n")
    print(table, end="")
    if args.out:
        atomic_write_text(args.out, table)
    return 0 if res.ok else 1
