"""``fleetbench bench env``: simulator throughput at full fidelity, side by side with the same work
done with one Clarabel solve per environment per iteration (the official simulator's structure).

Both variants run the same scenario, seeds and action sequence in one process, so the ratio is a
like-for-like measurement on this machine. The official simulator's cost (about 45 ms per
30-iteration RL step at N = 7, docs/reference.md section 1) is quoted for context, not re-measured.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from fleetbench import scenarios
from fleetbench.scenarios.actions import ACTION_NAMES
from fleetbench.scenarios.policies import random_actions
from fleetbench.common.rundir import RunDir

from .config import PROTOCOL_CADENCE

OFFICIAL_MS_PER_STEP_N7 = 45.0


RIGHT = ACTION_NAMES.index("right")


def _time_env(scenario: str, num_envs: int, steps: int, seed: int, policy: str = "random", **overrides) -> dict:
    """``policy="crowded"``: every robot keeps choosing "right", a pile-up against the right wall
    (the scene a formation task or goals near one wall produce), the barrier QP's hardest regime.
    The pile-up forms in the first 20 steps, which are not timed; an episode lasts 100."""
    env = scenarios.make(scenario, num_envs=num_envs, seed=seed, **overrides)
    rng = np.random.default_rng(seed)
    result = env.reset()
    right = np.full((num_envs, env.num_agents), RIGHT)
    act = (lambda r: right) if policy == "crowded" else (lambda r: random_actions(rng, r.action_mask))
    for _ in range(20 if policy == "crowded" else 1):  # warm-up (compiled kernels, caches; the pile-up)
        result = env.step(act(result))
    fallbacks = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        result = env.step(act(result))
        fallbacks += int(result.info["solver_fallbacks"].sum())
    dt = time.perf_counter() - t0
    qps = steps * num_envs * -(-env.config.substeps // env.config.filter_every)  # barrier QPs solved
    return {"env_steps_per_s": steps * num_envs / dt, "ms_per_env_step": 1e3 * dt / (steps * num_envs),
            "solver_fallbacks": fallbacks, "fallback_share": fallbacks / qps}


def bench_energy(num_envs: int = 16, n: int = 7, steps: int = 200, seed: int = 0, repeats: int = 3, echo=print) -> dict:
    """Cost of the battery model and the masks on top of the bare simulator (same actions, one run).

    Two whole 100-step episodes per variant: the masks' predictive rollouts only run for robots
    near the limit, which a random policy reaches late in an episode."""
    variants = {"simulator only (battery off)": dict(battery="off"),
                "+ predictor battery (numpy path)": dict(energy_method="numpy"),
                "+ predictor battery (BLAS kernel)": dict(energy_method="blas"), "+ predictor battery": dict(),
                "+ paper mask": dict(mask="paper"), "+ invariant mask": dict(mask="invariant")}
    best = {}
    for _ in range(repeats):  # interleaved repeats, best of each: robust to background load
        for name, kw in variants.items():
            t = _time_env(f"navigation-n{n}", num_envs, steps, seed, **kw)["ms_per_env_step"]
            best[name] = min(best.get(name, np.inf), t)
    base = best["simulator only (battery off)"]
    echo(f"\nenergy model and masks, N = {n}, E = {num_envs} (best of {repeats}):")
    for name, t in best.items():
        echo(f"  {name:32s} {t:.3f} ms/env-step  ({100 * (t / base - 1):+.0f}%)")
    return {"N": n, "E": num_envs, "ms_per_env_step": best}


def bench_env(sizes=(4, 7, 14), envs=(1, 16, 64), steps: int = 40, clarabel_steps: int = 3, seed: int = 0,
              out: str | None = None, echo=print) -> list[dict]:
    """Simulator only (battery off): the fast QP path against one Clarabel solve per env per iteration,
    and the fast path in a crowded scene (every robot driving into the right wall) against random actions."""
    rows = []
    echo(f"{'N':>3} {'E':>4} {'fast env-steps/s':>17} {'ms/env-step':>12} {'clarabel env-steps/s':>21} "
         f"{'speed-up':>9} {'vs official':>12} {'crowded ms/env-step':>20} {'x random':>9} {'fallbacks':>10}")
    for n in sizes:
        for e in envs:
            name = f"navigation-n{n}"
            timed = max(steps // max(1, e // 16), 5)
            fast = _time_env(name, e, timed, seed, battery="off")
            crowded = _time_env(name, e, min(80, timed), seed, policy="crowded", battery="off")  # within one episode
            slow = _time_env(name, e, clarabel_steps, seed, qp_method="clarabel", battery="off")
            row = {"N": n, "E": e, "fast": fast, "clarabel": slow, "crowded": crowded,
                   "crowded_vs_random": crowded["ms_per_env_step"] / fast["ms_per_env_step"],
                   "speedup_vs_clarabel": fast["env_steps_per_s"] / slow["env_steps_per_s"],
                   "speedup_vs_official_quote": (OFFICIAL_MS_PER_STEP_N7 / fast["ms_per_env_step"]) if n == 7 else None}
            rows.append(row)
            off = f"{row['speedup_vs_official_quote']:.0f}x" if n == 7 else "-"
            echo(f"{n:>3} {e:>4} {fast['env_steps_per_s']:>17.0f} {fast['ms_per_env_step']:>12.3f} "
                 f"{slow['env_steps_per_s']:>21.1f} {row['speedup_vs_clarabel']:>8.1f}x {off:>12} "
                 f"{crowded['ms_per_env_step']:>20.3f} {row['crowded_vs_random']:>8.1f}x {crowded['fallback_share']:>10.2%}")
    energy = bench_energy(seed=seed, echo=echo) if 7 in sizes and 16 in envs else None
    if out:
        from fleetbench.common import atomic_write_text

        atomic_write_text(out, json.dumps({"simulator": rows, "energy": energy}, indent=2) + "\n")
    return rows


def matmul_peak_gflops(threads: int, dtype: str = "fp32", seconds: float = 0.5) -> float:
    """This CPU's measured matmul throughput (GFLOP/s): the best of square GEMMs of 1024 and 2048,
    as close to the arithmetic peak as torch gets here."""
    import torch

    dt = {"fp32": torch.float32, "bf16": torch.bfloat16}[dtype]
    best = 0.0
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for n in (1024, 2048):
            a, b = torch.randn(n, n, dtype=dt), torch.randn(n, n, dtype=dt)
            a @ b
            reps, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds / 2:
                a @ b
                reps += 1
            best = max(best, 2 * n**3 * reps / (time.perf_counter() - t0) / 1e9)
    finally:
        torch.set_num_threads(old)
    return best


def training_flops_per_env_step(algo) -> float:
    """Matmul FLOPs that one environment step costs a recurrent MAPPO-family algorithm: its N agent
    samples through every network once while acting and ``3 x ppo_epochs`` times in the update
    (forward + backward ~ 3 forwards). Evaluation is not included."""
    cfg, h = algo.cfg, algo.cfg.hidden
    nets = [(algo.obs_dim, algo.num_actions), (algo.state_dim, 1)] + ([(algo.state_dim, 1)] if algo.uses_cost else [])
    macs = sum(d * h + 2 * h * 3 * h + h * h + h * o for d, o in nets)  # inp, GRU (ih + hh), mid, out
    return 2.0 * macs * algo.num_agents * (1 + 3 * cfg.ppo_epochs)


SHARES = ("sim", "inference", "update", "eval", "checkpoint")


def run_rates(log: list[dict]) -> dict:
    """The rates a run's metrics.jsonl says it trained at: "training alone" is the env steps of its
    updates over their logged time (simulation + inference + update, what each row's steps_per_s
    measures), "end to end" its steps over its wall time (evaluations and checkpoints included) and
    "without evaluation" the same wall time less the evaluations'."""
    ups = [r for r in log if r["kind"] == "update"]
    evals = [r for r in log if r["kind"] == "eval"]
    per = ups[0]["env_steps"] // ups[0]["update"]
    steps = per * len(ups)
    alone = sum(per / r["steps_per_s"] for r in ups)
    # a row's wall_s is the run's clock when the update ended: the last evaluation comes after it
    wall = ups[-1]["wall_s"] + sum(r["eval_s"] for r in evals if r["update"] == ups[-1]["update"])
    eval_s = sum(r["eval_s"] for r in evals)
    shares = {k: sum(r[f"share_{k}"] * per / r["steps_per_s"] for r in ups) / wall for k in ("sim", "inference", "update")}
    shares["eval"] = eval_s / wall
    shares["checkpoint"] = max(0.0, 1.0 - sum(shares.values()))  # checkpoints, logging, after_rollout
    return {"updates": len(ups), "evaluations": len(evals), "env_steps": steps, "training_alone": steps / alone,
            "end_to_end": steps / wall, "without_evaluation": steps / max(wall - eval_s, 1e-9), "shares": shares}


def bench_train(algo: str = "sea-mappo", scenario: str = "navigation-n7", updates: int = 4, seed: int = 0,
                threads: int = 2, precisions: tuple[str, ...] = ("fp32", "bf16"), eval_period: int = 2,
                keep: str | None = None, extra: dict | None = None, echo=print) -> list[dict]:
    """End-to-end training throughput at the paper's configuration, for each precision: a real
    ``fleetbench train`` process (what a user runs, from a cold start) of ``updates`` updates with an
    evaluation and a checkpoint every ``eval_period`` updates (a reproduction profile's cadence, exactly:
    ``PROTOCOL_CADENCE``; a user's run under the default floor evaluates less often). Every rate is read from that run's own metrics.jsonl
    (:func:`run_rates`), so the benchmark's "training alone" is the rate the run logs; the ratio to the
    float32 matmul floor is measured here. ``keep``: leave the runs in this folder."""
    import subprocess
    import sys
    import tempfile

    from fleetbench.common.hardware import cpu_description, cpu_summary

    from .identity import resolve
    from .trainer import build

    cpu = cpu_description()
    echo(f"CPU: {cpu_summary(cpu)}, "
         f"{threads} torch thread(s)")
    peak = matmul_peak_gflops(threads, "fp32")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(keep) if keep else Path(tmp)
        for precision in precisions:
            over = {**PROTOCOL_CADENCE, "train.eval_every": str(eval_period / updates),
                    "train.checkpoint_every": str(eval_period), "train.torch_threads": str(threads),
                    "precision": precision, **(extra or {})}
            spec = resolve(algo, scenario, seed, over)
            per_update = spec.algo_cfg.num_envs * spec.algo_cfg.rollout_steps
            run = root / f"{algo}-{precision}"
            if run.exists():  # a finished run would be "nothing to do", and its old log timed again
                from fleetbench.common import ConfigError

                raise ConfigError(f"keep: {run} exists; name an empty folder (the benchmark times a fresh run)")
            cmd = [sys.executable, "-m", "fleetbench", "train", "--algo", algo, "--scenario", scenario, "--seed",
                   str(seed), "--steps", str(updates * per_update), "--out", str(run), "--quiet"]
            for k, v in over.items():
                cmd += ["--set", f"{k}={v}"]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"bench train: `{' '.join(cmd)}` failed: {(proc.stderr or proc.stdout).strip()[-400:]}")
            r = run_rates(RunDir(run).read_log())
            flops = training_flops_per_env_step(build(spec, "cpu")[1])
            floor = peak * 1e9 / flops
            ratio = r["end_to_end"] / rows[0]["env_steps_per_s"] if rows else 1.0
            echo(f"{algo} on {scenario}, {spec.algo_cfg.precision}: {r['end_to_end']:.0f} env-steps/s end to end "
                 f"({ratio:.2f}x the first; one `fleetbench train` process from a cold start, {r['updates']} updates, "
                 f"{r['evaluations']} evaluations of {spec.trainer_cfg.eval_envs} envs)")
            echo(f"    without evaluation {r['without_evaluation']:.0f}; training alone (what metrics.jsonl logs: "
                 f"simulation, inference, update) {r['training_alone']:.0f} env-steps/s")
            echo("    shares: " + ", ".join(f"{k} {r['shares'][k]:.0%}" for k in SHARES))
            echo(f"    float32 matmul floor: {floor:.0f} env-steps/s ({peak:.0f} GFLOP/s measured, "
                 f"{flops / 1e6:.1f} MFLOP per env step); this run is {r['end_to_end'] / floor:.2f}x it end to end, "
                 f"{r['training_alone'] / floor:.2f}x training alone")
            rows.append({"algo": algo, "scenario": scenario, "precision": spec.algo_cfg.precision,
                         "env_steps_per_s": r["end_to_end"], "without_evaluation": r["without_evaluation"],
                         "training_alone": r["training_alone"], "shares": r["shares"], "run": str(run) if keep else None,
                         "fp32_floor_env_steps_per_s": floor, "ratio_to_fp32_floor": r["end_to_end"] / floor,
                         "fp32_matmul_gflops": peak, "cpu": cpu, "threads": threads})
    return rows


#: The parity study's arms: MAPPO as configured, SEA-MAPPO with the recipe that learns under the
#: motion-driven battery (the invariant mask, raw safety-term units: docs/reproduction.md).
PARITY_ARMS = {"mappo": {}, "sea-mappo": {"env.mask": "invariant", "env.term_units": "raw"}}


def bench_parity(steps: int = 51_200, seeds: tuple[int, ...] = (0, 1, 2), runs: str = "results/parity",
                 out: str = "paper_figures", workers: int | None = None, scenario: str = "navigation-n7",
                 echo=print) -> dict:
    """bf16 against float32 at the same budget: every arm x seed x precision as a resumable matrix
    (finished runs are skipped), then the table and curves (analysis/parity.py)."""
    from fleetbench.analysis.parity import write_parity

    from .matrix import expand, run_matrix

    jobs = []
    for algo, over in PARITY_ARMS.items():
        jobs += expand([algo], [scenario], seeds, steps, {**PROTOCOL_CADENCE, "train.eval_every": "0.0625", **over},
                       {p: {"precision": p} for p in ("fp32", "bf16")})
    run_matrix(jobs, runs, workers=workers, echo=echo)
    res = write_parity(runs, out)
    for line in res["lines"]:
        echo(line)
    return res


def bench_collisions(n: int = 14, env_steps: int = 1_000_000, num_envs: int = 64, seed: int = 0,
                     echo=print, **overrides) -> dict:
    """Random filtered actions (uniform over the allowed ones, full episodes with autoreset) for
    ``env_steps`` env-steps: collisions by the testbed's physical rule (centres closer than the
    robot's diameter, every iteration), boundary violations, brakes, depletions, and the smallest
    centre distance at the end of a step. The physical certificate's target: 0 collisions at N = 14;
    with ``mask="invariant"``, the battery-aware barrier's: 0 depletions (docs/energy.md 6)."""
    from fleetbench.scenarios.cbf import pairs

    env = scenarios.make(f"navigation-n{n}", num_envs=num_envs, seed=seed, **overrides)
    rng = np.random.default_rng(seed)
    r = env.reset()
    i, j = pairs(n)
    counts = {"collisions": 0, "boundary_violations": 0, "solver_brakes": 0, "solver_fallbacks": 0,
              "depletion_events": 0}
    least = np.inf
    steps = -(-env_steps // num_envs)
    t0 = time.perf_counter()
    for k in range(steps):
        r = env.step(random_actions(rng, r.action_mask))
        for key in counts:
            counts[key] += int(r.info[key].sum())
        p = env.poses[..., :2]
        least = min(least, float(np.sqrt(np.sum((p[:, i] - p[:, j]) ** 2, axis=-1)).min()))
        if echo and (k + 1) % max(1, steps // 10) == 0:
            echo(f"  {(k + 1) * num_envs:,} env-steps: {counts}, smallest centre distance {least:.4f} m")
    out = {"N": n, "env_steps": steps * num_envs, **counts, "min_centre_distance_m": least,
           "certificate": env.config.certificate, "seconds": time.perf_counter() - t0}
    if echo:
        echo(json.dumps(out))
    return out


#: torch.profiler op names -> the breakdown's categories (self CPU time; the rest is "elementwise")
_PROFILE_CATEGORIES = {
    "matmul": ("aten::mm", "aten::addmm", "aten::bmm"),
    "copies, gathers, casts": ("aten::copy_", "aten::index", "aten::cat", "aten::stack", "aten::clone",
                               "aten::_to_copy", "aten::contiguous", "aten::index_select", "aten::gather"),
    "optimizer and clipping": ("aten::_fused_adam_", "aten::linalg_vector_norm", "Optimizer.step#Adam.step",
                               "aten::_foreach_norm", "aten::_foreach_mul_", "aten::addcdiv_", "aten::lerp_",
                               "aten::sqrt", "aten::addcmul_"),
    "layer norm": ("aten::native_layer_norm", "aten::native_layer_norm_backward"),
    "GRU scan's own Python loop": ("_GRUScan", "_GRUScanBackward"),
}


def _profile_breakdown(fn) -> dict[str, float]:
    """Seconds of one call of ``fn`` by category (self CPU time of the torch ops, on the calling
    thread, which waits for the other threads' share); "Python and dispatch" is the wall time that
    no op accounts for."""
    from torch.profiler import ProfilerActivity, profile

    t0 = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    wall = time.perf_counter() - t0
    out = {k: 0.0 for k in _PROFILE_CATEGORIES} | {"elementwise": 0.0}
    for e in prof.key_averages():
        cat = next((k for k, names in _PROFILE_CATEGORIES.items() if e.key in names), None)
        if cat is None and not e.key.startswith("aten::"):
            continue  # autograd and profiler bookkeeping nodes: their children are counted
        out[cat or "elementwise"] += e.self_cpu_time_total / 1e6
    out["Python and dispatch"] = max(0.0, wall - sum(out.values()))
    out["wall (profiled)"] = wall
    return out


def bench_update(algo: str = "sea-mappo", scenario: str = "navigation-n7", rounds: int = 3, threads: int = 2,
                 precision: str = "fp32", seed: int = 0, profile: bool = False, extra: dict | None = None,
                 echo=print) -> dict:
    """One PPO update at the paper's configuration against the reference implementation's update
    (marlbenchmark/on-policy rMAPPO, rebuilt shape for shape in bench/peer.py) at its own MPE shapes
    and at ours, interleaved (ours, theirs, theirs at our shapes; ``rounds`` times) in one process.
    The update is ours on a real rollout of ``scenario`` (restored to the same weights every
    round); the target is ours <= theirs x the ratio of matmul work per sample. ``extra``: other
    settings of ours (the reference follows its rollout, network and PPO sizes)."""
    import copy

    import torch

    from fleetbench.common.hardware import cpu_description, cpu_summary, keep_freed_memory

    from .identity import resolve
    from .peer import PeerUpdate, matmul_macs
    from .trainer import _collect, build

    torch.set_num_threads(threads)
    keep_freed_memory()
    spec = resolve(algo, scenario, seed, {"precision": precision, "train.torch_threads": str(threads), **(extra or {})})
    cfg = spec.algo_cfg
    env, ours = build(spec, "cpu")
    res = env.reset()
    ours.begin(res)
    st = {"result": res, "ep_return": np.zeros(env.num_envs), "counters": {"cum_depletions": 0}}
    _collect(ours, env, st)
    buf = ours._buf
    _, state = ours.view(st["result"].obs, st["result"].state)
    last_v, last_c = ours.values_of(state)
    start = copy.deepcopy(ours.state_dict())

    def ours_update():
        ours.load_state_dict(copy.deepcopy(start))
        ours.ppo_update(buf, last_v, last_c)

    shape = dict(agents=env.num_agents, envs=cfg.num_envs, steps=cfg.rollout_steps, hidden=cfg.hidden,
                 epochs=cfg.ppo_epochs, minibatches=cfg.num_minibatches, chunk=cfg.chunk_length, seed=seed)
    mpe = (42, 294, 5)  # simple_spread at N = 7: observation, state (7 x 42), actions
    peers = {"on-policy shapes (MPE, obs 42, state 294)": PeerUpdate(*mpe, **shape),
             f"on-policy at our shapes (obs {ours.obs_dim}, state {ours.state_dim})":
                 PeerUpdate(ours.obs_dim, ours.state_dim, ours.num_actions, **shape)}
    nets = [(ours.obs_dim, ours.num_actions), (ours.state_dim, 1)] + ([(ours.state_dim, 1)] if ours.uses_cost else [])
    work = matmul_macs(nets, cfg.hidden) / matmul_macs([(mpe[0], mpe[2]), (mpe[1], 1)], cfg.hidden)
    cpu = cpu_description()
    echo(f"CPU: {cpu_summary(cpu)}; "
         f"torch {torch.__version__}, {threads} thread(s), {precision}")
    fns = {f"fleetbench {algo}": ours_update} | {k: p.run for k, p in peers.items()}
    for fn in fns.values():  # warm-up: kernels, caches, first allocations
        fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    per = cfg.num_envs * cfg.rollout_steps
    echo(f"PPO update of {per:,} env steps ({cfg.ppo_epochs} epochs x {cfg.num_minibatches} minibatches, hidden "
         f"{cfg.hidden}, chunks of {cfg.chunk_length}), seconds over {rounds} interleaved rounds:")
    for k, v in times.items():
        echo(f"  {k:48s} median {np.median(v):6.2f}  (" + " ".join(f"{x:.2f}" for x in v) + ")")
    name, ref = f"fleetbench {algo}", next(iter(peers))
    ratios = [a / b for a, b in zip(times[name], times[ref])]
    echo(f"  ours / theirs per round: median {np.median(ratios):.3f} (" + " ".join(f"{r:.2f}" for r in ratios)
         + f"); target <= {work:.3f}, the matmul work per sample ours / theirs")
    out = {"cpu": cpu, "threads": threads, "precision": precision, "seconds": times, "ratio_per_round": ratios,
           "matmul_work_ratio": work, "target_met": bool(np.median(ratios) <= work)}
    if profile:
        out["breakdown"] = {k: _profile_breakdown(fn) for k, fn in fns.items() if not k.startswith("on-policy at")}
        cats = list(next(iter(out["breakdown"].values())))
        echo("breakdown (torch.profiler, one profiled call each; seconds):")
        echo(f"  {'':48s} " + " ".join(f"{k[:12]:>12s}" for k in out["breakdown"]))
        for c in cats:
            echo(f"  {c:48s} " + " ".join(f"{b[c]:12.2f}" for b in out["breakdown"].values()))
    return out
