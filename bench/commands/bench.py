"""``fleetbench bench``: performance benchmarks."""

from __future__ import annotations

from .options import POSITIVE, NONNEG, out_dir, out_file, seed_option, parse_overrides


def add(sub, algos: list[str], scens: list[str]) -> None:
    b = sub.add_parser("bench", help="performance benchmarks")
    bsub = b.add_subparsers(dest="what", required=True, metavar="WHAT")
    be = bsub.add_parser("env", help="simulator env-steps/s, fast path vs one Clarabel solve per env per iteration")
    be.add_argument("--sizes", type=POSITIVE, nargs="+", default=[4, 7, 14], help="fleet sizes N")
    be.add_argument("--envs", type=POSITIVE, nargs="+", default=[1, 16, 64], help="batch sizes E")
    be.add_argument("--steps", type=POSITIVE, default=40, help="RL steps timed for the fast path (at E = 16)")
    be.add_argument("--clarabel-steps", type=POSITIVE, default=3, help="RL steps timed for the Clarabel variant")
    seed_option(be)
    be.add_argument("--out", type=out_file, default=None, help="also write the rows as JSON here")
    be.set_defaults(func=run_env)
    bc = bsub.add_parser("collisions", help="random filtered actions: collisions by the physical rule (centres "
                         "< 0.11 m) and depletions over many env-steps")
    bc.add_argument("--n", type=POSITIVE, default=14, help="fleet size (navigation-nN)")
    bc.add_argument("--env-steps", type=POSITIVE, default=1_000_000, help="env-steps in all")
    bc.add_argument("--envs", type=POSITIVE, default=64, help="batched environments")
    bc.add_argument("--seed", type=int, default=0, help="seed")
    bc.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario overrides, e.g. certificate=classic")
    bc.set_defaults(func=run_collisions)
    bt = bsub.add_parser("train", help="end-to-end training throughput at the paper's configuration")
    bt.add_argument("--algo", default="sea-mappo", choices=algos, help="registered algorithm")
    bt.add_argument("--scenario", default="navigation-n7", choices=scens, help="registered scenario")
    bt.add_argument("--updates", type=POSITIVE, default=4,
                    help="PPO updates per precision, in one `fleetbench train` process from a cold start")
    bt.add_argument("--eval-period", type=POSITIVE, default=2,
                    help="evaluate and checkpoint every this many updates (a protocol's cadence: "
                         "train.eval_min_steps=0)")
    bt.add_argument("--threads", type=POSITIVE, default=2, help="torch threads")
    bt.add_argument("--precision", nargs="+", choices=("fp32", "bf16"), default=["fp32", "bf16"],
                    help="network precisions to time, in one run (ratios are against the first)")
    bt.add_argument("--keep", type=out_dir, default=None, help="leave the timed runs in this folder")
    bt.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="other settings of the timed runs (as for train)")
    bt.set_defaults(func=run_train)
    bu = bsub.add_parser("update", help="the PPO update alone against the reference implementation's (on-policy "
                         "rMAPPO's shapes), interleaved in one process")
    bu.add_argument("--algo", default="sea-mappo", choices=algos, help="registered algorithm (a recurrent MAPPO)")
    bu.add_argument("--scenario", default="navigation-n7", choices=scens, help="registered scenario")
    bu.add_argument("--rounds", type=POSITIVE, default=3, help="interleaved rounds (after a warm-up one)")
    bu.add_argument("--threads", type=POSITIVE, default=2, help="torch threads")
    bu.add_argument("--precision", choices=("fp32", "bf16"), default="fp32", help="our network precision")
    bu.add_argument("--profile", action="store_true", help="also a torch.profiler breakdown of each update")
    bu.add_argument("--out", type=out_file, default=None, help="also write the result as JSON here")
    bu.set_defaults(func=run_update)
    bo = bsub.add_parser("peer", help="end-to-end training speed against marlbenchmark/on-policy itself (its own "
                         "virtual environment), interleaved rounds")
    bo.add_argument("--onpolicy", required=True, metavar="CHECKOUT", help="a checkout of marlbenchmark/on-policy")
    bo.add_argument("--venv", default=None, help="its virtual environment (default: CHECKOUT/.fleetbench-peer-venv)")
    bo.add_argument("--rounds", type=POSITIVE, default=3, help="interleaved rounds")
    bo.add_argument("--threads", type=POSITIVE, default=2, help="torch threads on both sides")
    bo.add_argument("--out", type=out_file, default=None, help="also write the result as JSON here")
    bo.set_defaults(func=run_peer)
    bp = bsub.add_parser("parity", help="bf16 vs float32 learning parity: MAPPO and SEA-MAPPO, seeds x precisions")
    bp.add_argument("--steps", type=POSITIVE, default=51_200, help="env steps per run")
    bp.add_argument("--seeds", type=NONNEG, nargs="+", default=[0, 1, 2], help="seeds per arm and precision")
    bp.add_argument("--runs", type=out_dir, default="results/parity", help="run directories (resumable)")
    bp.add_argument("--out", type=out_dir, default="paper_figures", help="where the table and figure go")
    bp.add_argument("--workers", type=POSITIVE, default=None, help="parallel runs (default: one per core)")
    bp.set_defaults(func=run_parity)


def run_env(args) -> int:
    from fleetbench.bench.perf import bench_env

    bench_env(sizes=tuple(args.sizes), envs=tuple(args.envs), steps=args.steps, clarabel_steps=args.clarabel_steps,
              seed=args.seed, out=args.out)
    return 0


def run_collisions(args) -> int:
    from fleetbench.bench.perf import bench_collisions

    over = {k.removeprefix("env."): v for k, v in parse_overrides(args.set).items()}
    res = bench_collisions(n=args.n, env_steps=args.env_steps, num_envs=args.envs, seed=args.seed, **over)
    return 0 if res["collisions"] == 0 else 1


def run_train(args) -> int:
    from fleetbench.bench.perf import bench_train

    bench_train(args.algo, args.scenario, args.updates, threads=args.threads, precisions=tuple(args.precision),
                eval_period=args.eval_period, keep=args.keep, extra=parse_overrides(args.set))
    return 0


def _write_result(out: str | None, res: dict) -> int:
    """``--out``: the benchmark's result as JSON (written whole, then renamed)."""
    if out:
        import json

        from fleetbench.common import atomic_write_text

        atomic_write_text(out, json.dumps(res, indent=2) + "\n")
    return 0


def run_update(args) -> int:
    from fleetbench.bench.perf import bench_update

    return _write_result(args.out, bench_update(args.algo, args.scenario, args.rounds, args.threads, args.precision,
                                                profile=args.profile))


def run_peer(args) -> int:
    from fleetbench.bench.peer_onpolicy import bench_peer

    return _write_result(args.out, bench_peer(args.onpolicy, args.venv, args.rounds, threads=args.threads))


def run_parity(args) -> int:
    from fleetbench.bench.perf import bench_parity

    bench_parity(args.steps, tuple(args.seeds), args.runs, args.out, args.workers)
    return 0
