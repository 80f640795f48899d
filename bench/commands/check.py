"""``fleetbench check``: the conformance kit: does a registered plugin keep the contracts?"""

from __future__ import annotations



def add(sub, algos: list[str], scens: list[str]) -> None:
    ck = sub.add_parser("check", help="the conformance kit: does a registered plugin keep the contracts?")
    cksub = ck.add_subparsers(dest="what", required=True, metavar="WHAT")
    cka = cksub.add_parser("algorithm", help="the algorithm interface (algorithms/base.py) on a scenario")
    cka.add_argument("name", choices=algos, help="registered algorithm")
    cka.add_argument("--scenario", default="navigation-n4", choices=scens, help="scenario to check it on")
    cks = cksub.add_parser("scenario", help="the scenario contract (scenarios/base.py)")
    cks.add_argument("name", choices=scens, help="registered scenario")
    for q in (cka, cks):
        q.set_defaults(func=run)


def run(args) -> int:
    from fleetbench.bench.conformance import check_algorithm, check_scenario, registry_stays_light

    if args.what == "algorithm":
        from fleetbench.algorithms import algorithm_entry

        algorithm_entry(args.name)  # unknown name -> one-line error
        checks = check_algorithm(args.name, args.scenario) + [registry_stays_light(args.name)]
    else:
        from fleetbench import scenarios
        scenarios.scenario_config(args.name)
        checks = check_scenario(args.name)
    for c in checks:
        print(c.line())
    failed = sum(not c.ok for c in checks)
    print(f"{len(checks) - failed} passed, {failed} failed")
    return 1 if failed else 0
