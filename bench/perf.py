"""``fleetbench bench env``: simulator throughput at full fidelity, side by side with the same work
done with one Clarabel solve per environment per iteration (the official simulator's structure).

Both variants run the same scenario, seeds and action sequence in one process, so the ratio is a
like-for-like measurement on this machine. The official simulator's cost (about 45 ms per
30-iteration RL step at N = 7, REFERENCE section 1 / issue 2) is quoted for context, not re-measured.
"""

from __future__ import annotations

import json
import time

import numpy as np

import scenarios
from scenarios.policies import random_actions

OFFICIAL_MS_PER_STEP_N7 = 45.0


def _time_env(scenario: str, num_envs: int, steps: int, seed: int, **overrides) -> dict:
    env = scenarios.make(scenario, num_envs=num_envs, seed=seed, **overrides)
    rng = np.random.default_rng(seed)
    result = env.reset()
    result = env.step(random_actions(rng, result.action_mask))  # warm-up (compiled kernels, caches)
    fallbacks = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        result = env.step(random_actions(rng, result.action_mask))
        fallbacks += int(result.info["solver_fallbacks"].sum())
    dt = time.perf_counter() - t0
    return {"env_steps_per_s": steps * num_envs / dt, "ms_per_env_step": 1e3 * dt / (steps * num_envs),
            "solver_fallbacks": fallbacks}


def bench_energy(num_envs: int = 16, n: int = 7, steps: int = 200, seed: int = 0, repeats: int = 3, echo=print) -> dict:
    """Cost of the battery model and the masks on top of the bare simulator (same actions, one run).

    Two whole 100-step episodes per variant: the masks' predictive rollouts only run for robots
    near the limit, which a random policy reaches late in an episode."""
    variants = {"simulator only (battery off)": dict(battery="off"),
                "+ predictor battery (numpy path)": dict(energy_method="numpy"), "+ predictor battery": dict(),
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
    """Simulator only (battery off): the fast QP path against one Clarabel solve per env per iteration."""
    rows = []
    echo(f"{'N':>3} {'E':>4} {'fast env-steps/s':>17} {'ms/env-step':>12} {'clarabel env-steps/s':>21} "
         f"{'speed-up':>9} {'vs official':>12}")
    for n in sizes:
        for e in envs:
            name = f"navigation-n{n}"
            fast = _time_env(name, e, max(steps // max(1, e // 16), 5), seed, battery="off")
            slow = _time_env(name, e, clarabel_steps, seed, qp_method="clarabel", battery="off")
            row = {"N": n, "E": e, "fast": fast, "clarabel": slow,
                   "speedup_vs_clarabel": fast["env_steps_per_s"] / slow["env_steps_per_s"],
                   "speedup_vs_official_quote": (OFFICIAL_MS_PER_STEP_N7 / fast["ms_per_env_step"]) if n == 7 else None}
            rows.append(row)
            off = f"{row['speedup_vs_official_quote']:.0f}x" if n == 7 else "-"
            echo(f"{n:>3} {e:>4} {fast['env_steps_per_s']:>17.0f} {fast['ms_per_env_step']:>12.3f} "
                 f"{slow['env_steps_per_s']:>21.1f} {row['speedup_vs_clarabel']:>8.1f}x {off:>12}")
    energy = bench_energy(seed=seed, echo=echo) if 7 in sizes and 16 in envs else None
    if out:
        from common import atomic_write_text

        atomic_write_text(out, json.dumps({"simulator": rows, "energy": energy}, indent=2) + "\n")
    return rows


def bench_train(algo: str = "sea-mappo", scenario: str = "navigation-n7", updates: int = 3, seed: int = 0,
                threads: int = 2, precisions: tuple[str, ...] = ("fp32", "bf16"), echo=print) -> list[dict]:
    """End-to-end training throughput at the paper's configuration, with the time shares, for each
    network precision in one run (the same seed, so the same rollouts up to the precision)."""
    import tempfile

    from .trainer import resolve, train

    rows = []
    for precision in precisions:
        spec = resolve(algo, scenario, seed, {"train.eval_every": "1", "train.torch_threads": str(threads),
                                              "precision": precision})
        steps = updates * spec.algo_cfg.num_envs * spec.algo_cfg.rollout_steps
        with tempfile.TemporaryDirectory() as d:
            train(spec, steps, d, progress=False, echo=lambda s: None)
            log = [json.loads(line) for line in open(f"{d}/metrics.jsonl")]
        ups = [r for r in log if r["kind"] == "update"]
        ups = ups[1:] or ups  # skip the warm-up update
        sps = float(np.mean([r["steps_per_s"] for r in ups]))
        shares = {k: float(np.mean([r[k] for r in ups])) for k in ("share_sim", "share_inference", "share_update")}
        ratio = sps / rows[0]["env_steps_per_s"] if rows else 1.0
        echo(f"{algo} on {scenario}, {precision}: {sps:.0f} env-steps/s ({ratio:.2f}x; mean of {len(ups)} updates "
             f"after the first; sim {shares['share_sim']:.0%}, rollout inference {shares['share_inference']:.0%}, "
             f"update {shares['share_update']:.0%}; torch threads {threads})")
        rows.append({"algo": algo, "scenario": scenario, "precision": precision, "env_steps_per_s": sps, **shares})
    return rows
