"""``fleetbench bench env``: simulator throughput at full fidelity, side by side with the same work
done with one Clarabel solve per environment per iteration (the official simulator's structure).

Both variants run the same scenario, seeds and action sequence in one process, so the ratio is a
like-for-like measurement on this machine. The official simulator's cost (about 45 ms per
30-iteration RL step at N = 7, docs/reference.md section 1) is quoted for context, not re-measured.
"""

from __future__ import annotations

import json
import time

import numpy as np

from fleetbench import scenarios
from fleetbench.scenarios.actions import ACTION_NAMES
from fleetbench.scenarios.policies import random_actions
from fleetbench.common.rundir import RunDir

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


def bench_train(algo: str = "sea-mappo", scenario: str = "navigation-n7", updates: int = 4, seed: int = 0,
                threads: int = 2, precisions: tuple[str, ...] = ("fp32", "bf16"), eval_period: int = 2,
                echo=print) -> list[dict]:
    """End-to-end training throughput at the paper's configuration, for each precision in one run:
    env-steps/s over a whole run of ``updates`` updates (rollouts, updates, an evaluation and a
    checkpoint every ``eval_period`` updates: what a run of 100 x eval_period updates does at the
    default 1% cadence), the time shares, and the ratio to the float32 matmul floor measured here.
    "checkpoint" holds everything else too: checkpoints, log rows, setting the run up."""
    import tempfile

    from .trainer import build, train

    from .identity import resolve

    peak = matmul_peak_gflops(threads, "fp32")
    rows = []
    for precision in precisions:
        over = {"train.eval_every": str(eval_period / updates), "train.checkpoint_every": str(eval_period),
                "train.torch_threads": str(threads), "precision": precision}
        spec = resolve(algo, scenario, seed, over)
        per_update = spec.algo_cfg.num_envs * spec.algo_cfg.rollout_steps
        with tempfile.TemporaryDirectory() as d:
            train(spec, per_update, f"{d}/warm-up", progress=False, echo=lambda s: None)  # caches, kernels
            t0 = time.perf_counter()
            train(spec, updates * per_update, f"{d}/timed", progress=False, echo=lambda s: None)
            span = time.perf_counter() - t0
            log = RunDir(f"{d}/timed").read_log()
        ups = [r for r in log if r["kind"] == "update"]
        evals = [r for r in log if r["kind"] == "eval"]
        t = {k: sum(r[f"share_{k}"] * per_update / r["steps_per_s"] for r in ups) for k in ("sim", "inference", "update")}
        t["eval"] = sum(r["eval_s"] for r in evals)
        t["checkpoint"] = max(0.0, span - sum(t.values()))  # checkpoints, logging, setting up the run
        sps = len(ups) * per_update / span
        flops = training_flops_per_env_step(build(spec, "cpu")[1])
        floor = peak * 1e9 / flops
        shares = {k: t[k] / span for k in SHARES}
        ratio = sps / rows[0]["env_steps_per_s"] if rows else 1.0
        echo(f"{algo} on {scenario}, {precision}: {sps:.0f} env-steps/s end to end ({ratio:.2f}x the first; "
             f"{len(ups)} updates after a warm-up run, {len(evals)} evaluations of {spec.trainer_cfg.eval_envs} envs and "
             f"{len(ups) // eval_period} checkpoints; "
             f"torch threads {threads})")
        echo("    shares: " + ", ".join(f"{k} {shares[k]:.0%}" for k in SHARES)
             + f"; training alone (no evaluation): {len(ups) * per_update / (span - t['eval']):.0f} env-steps/s")
        echo(f"    float32 matmul floor: {floor:.0f} env-steps/s ({peak:.0f} GFLOP/s measured, "
             f"{flops / 1e6:.1f} MFLOP per env step); this run is {sps / floor:.2f}x it")
        rows.append({"algo": algo, "scenario": scenario, "precision": precision, "env_steps_per_s": sps,
                     "shares": shares, "fp32_floor_env_steps_per_s": floor, "ratio_to_fp32_floor": sps / floor,
                     "fp32_matmul_gflops": peak, "wall_s": span})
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
        jobs += expand([algo], [scenario], seeds, steps, {"train.eval_every": "0.0625", **over},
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
