"""``fleetbench energy telemetry | train | eval``: reproducible from a seed."""

from __future__ import annotations

import json
from dataclasses import asdict
import numpy as np

from fleetbench.scenarios.energy import TRIALS, evaluate, features_from_telemetry, generate_telemetry, load_telemetry
from fleetbench.scenarios.energy.predictor import (SHIPPED_WEIGHTS, NumpyPredictor, TrainConfig, latency_us,
                                        load_numpy_predictor, save_predictor, train_predictor)

#: Evaluation sets are generated with seeds the training set never uses.
HELDOUT_SEED, ZERO_SHOT_SEED = 10_001, 20_002


def cmd_telemetry(out: str, seed: int, robots: int, samples: int) -> dict:
    from fleetbench.scenarios.energy import write_telemetry

    data = generate_telemetry(robots=robots, samples_per_trial=samples, seed=seed)
    write_telemetry(data, out)
    return {"file": out, "samples": int(len(data["t"])), "robots": robots, "trials": list(TRIALS), "seed": seed}


def cmd_train(telemetry: str | None, out: str, seed: int, epochs: int, echo=print) -> dict:
    data = load_telemetry(telemetry) if telemetry else generate_telemetry(seed=seed)
    x, y = features_from_telemetry(data)
    model = train_predictor(x, y, TrainConfig(seed=seed, epochs=epochs), log=echo)
    meta = {"train": asdict(TrainConfig(seed=seed, epochs=epochs)), "samples": int(len(y)),
            "telemetry": telemetry or f"generated: 8 robots x {len(TRIALS)} trials x 1000 samples, seed {seed}",
            "metrics": heldout_metrics(NumpyPredictor.from_torch(model))}
    save_predictor(model, out, meta)
    return dict(meta, file=out)


def heldout_metrics(pred: NumpyPredictor, samples: int = 1000) -> dict:
    """Fresh held-out random-walk trial (robots as in training) and zero-shot robots (new parameters)."""
    held = generate_telemetry(robots=8, samples_per_trial=samples, trials=("random_walk",), seed=HELDOUT_SEED)
    zero = generate_telemetry(robots=7, samples_per_trial=samples, seed=ZERO_SHOT_SEED, robot_id_offset=100)
    return {"heldout_random_walk": evaluate(pred, held), "zero_shot_7_robots": evaluate(pred, zero)}


def cmd_eval(weights: str | None, telemetry: str | None, protocol: bool, seed: int, echo=print) -> dict:
    pred = load_numpy_predictor(weights or SHIPPED_WEIGHTS)
    out: dict = {"weights": str(weights or SHIPPED_WEIGHTS)}
    if telemetry:
        out["telemetry"] = evaluate(pred, load_telemetry(telemetry))
    else:
        out.update(heldout_metrics(pred))
    out["latency_us"] = {"batch_1": latency_us(pred, 1), "batch_112_fleet": latency_us(pred, 112)}
    try:
        import torch

        from fleetbench.scenarios.energy import load_predictor

        tm = load_predictor(weights or SHIPPED_WEIGHTS)
        x1 = torch.zeros(1, 11, dtype=torch.float64)
        import time

        with torch.no_grad():
            ts = []
            for _ in range(500):
                t0 = time.perf_counter()
                tm(x1)
                ts.append(time.perf_counter() - t0)
        out["latency_us"]["torch_batch_1"] = float(np.median(ts) * 1e6)
    except ImportError:  # pragma: no cover
        pass
    if protocol:  # leave-one-motion-pattern-out, as in ref [1]
        data = generate_telemetry(seed=seed)
        rows = {}
        for held in TRIALS:
            keep = data["trial"] != held
            x, y = features_from_telemetry({k: v[keep] for k, v in data.items()})
            model = NumpyPredictor.from_torch(train_predictor(x, y, TrainConfig(seed=seed)))
            test = generate_telemetry(robots=8, trials=(held,), seed=HELDOUT_SEED)
            rows[held] = evaluate(model, test)
            echo(f"held out {held:12s} teacher-forced R2 {rows[held]['teacher_forced']['r2']:.3f}  "
                 f"autoregressive R2 {rows[held]['autoregressive']['r2']:.3f}")
        out["leave_one_pattern_out"] = rows
    return out


def dumps(d: dict) -> str:
    return json.dumps(d, indent=2, default=float)


def _episodes(env, policy, episodes: int, terms: dict | None = None) -> list[dict]:
    """Metrics of the first ``episodes`` episodes that end under ``policy(env, action_mask)``.

    Each episode's dict adds ``depletion_steps``, the episode step (0-based) of each depletion
    event. ``terms``, if given, accumulates the absolute sum of each reward term over all steps.
    """
    result = env.reset()
    done_eps: list[dict] = []
    dep_steps: list[list[int]] = [[] for _ in range(env.num_envs)]
    while len(done_eps) < episodes:
        t = env.t.copy()
        result = env.step(policy(env, result.action_mask))
        for e in np.flatnonzero(result.info["depletion_events"]):
            dep_steps[e] += [int(t[e])] * int(result.info["depletion_events"][e])
        if terms is not None:
            for name, val in result.reward_terms.items():
                terms[name] = terms.get(name, 0.0) + float(np.abs(val).sum())
        if "episode" in result.info:
            ep = result.info["episode"]
            for e in np.flatnonzero(ep["done"]):
                done_eps.append({k: float(v[e]) for k, v in ep.items() if k != "done"} | {"depletion_steps": dep_steps[e]})
                dep_steps[e] = []
    return done_eps[:episodes]


def cmd_sim2real(scenario: str, episodes: int, seed: int, envs: int = 8) -> dict:
    """Paper 4.3 / 6.4 in simulation: the battery follows the physical model's measured power while
    the mask keeps using the predictor; reports the predictor's R^2 against the measurements."""
    from fleetbench import scenarios
    from fleetbench.scenarios.policies import GoToGoal

    env = scenarios.make(scenario, num_envs=envs, seed=seed, battery="measured", mask="paper")
    done_eps = _episodes(env, GoToGoal(seed=seed), episodes)
    agg = {k: float(np.mean([d[k] for d in done_eps])) for k in done_eps[0] if k != "depletion_steps"}
    return {"scenario": scenario, "episodes": episodes, "robot_trials": episodes * env.num_agents,
            "goal_completion": agg["goal_completion"], "depletion_events": sum(len(d["depletion_steps"]) for d in done_eps),
            "mean_final_battery": agg["mean_battery"], "predictor_r2_vs_measured": env._battery.predictor_r2()}


def _random(seed: int):
    from fleetbench.scenarios.policies import random_actions

    rng = np.random.default_rng(seed)
    return lambda env, mask: random_actions(rng, mask)


def calibrate_row(scenario: str, capacity: float, episodes: int, seed: int, envs: int = 16, **overrides) -> dict:
    """One row of the calibration (docs/energy.md 4), mask off: a uniformly random policy (how much of
    the fleet it depletes and when) and the scripted go-to-goal (final battery, its spread across the
    fleet, depletion, and each reward term's share of the task term under the paper's weights)."""
    from fleetbench import scenarios
    from fleetbench.scenarios.policies import GoToGoal

    env = scenarios.make(scenario, num_envs=envs, seed=seed, mask="off", capacity_J=capacity, **overrides)
    rand = _episodes(env, _random(seed), episodes)
    env = scenarios.make(scenario, num_envs=envs, seed=seed, mask="off", capacity_J=capacity, **overrides)
    terms: dict = {}
    gtg = _episodes(env, GoToGoal(seed=seed), episodes, terms)
    mean = lambda eps, k: float(np.mean([d[k] for d in eps]))  # noqa: E731
    steps = [t for d in rand for t in d["depletion_steps"]]
    horizon = env.config.horizon
    return {"capacity_J": capacity,
            "random_depletion_rate": mean(rand, "depletion_rate"),
            "random_max_depletion_rate": float(max(d["depletion_rate"] for d in rand)),
            "random_depletions": len(steps),
            "random_early_share": float(np.mean(np.array(steps) < horizon - 10)) if steps else float("nan"),
            "go_to_goal_mean_battery": mean(gtg, "mean_battery"),
            "go_to_goal_battery_variance": mean(gtg, "battery_variance"),
            "go_to_goal_depletion_events": sum(len(d["depletion_steps"]) for d in gtg),
            "go_to_goal_goal_completion": mean(gtg, "goal_completion"),
            "go_to_goal_mean_length": mean(gtg, "length"),
            "energy_to_task": PAPER_WEIGHTS["energy"] * terms["energy"] / terms["task"],
            "balance_to_task": PAPER_WEIGHTS["balance"] * terms["balance"] / terms["task"]}


#: EA-MAPPO's weights of the energy and balance terms (paper 3.6: beta, gamma_b).
PAPER_WEIGHTS = {"energy": 0.4, "balance": 0.2}


def mask_table(scenario: str, episodes: int, seed: int, envs: int = 16, **overrides) -> dict:
    """Depletion events of a random policy that samples only allowed actions, per mask mode."""
    from fleetbench import scenarios
    rows = {}
    for mode in ("off", "threshold", "paper", "invariant"):
        env = scenarios.make(scenario, num_envs=envs, seed=seed, mask=mode, **overrides)
        rows[mode] = sum(len(d["depletion_steps"]) for d in _episodes(env, _random(seed), episodes))
    return rows


def settled_drain(scenario: str, seed: int = 0, envs: int = 4, settle: int = 12, **overrides) -> float:
    """The most battery a robot uses in one RL step of null after ``settle`` null steps from rest."""
    from fleetbench import scenarios
    env = scenarios.make(scenario, num_envs=envs, seed=seed, **overrides)
    env.reset()
    null = np.zeros((envs, env.num_agents), dtype=np.int64)
    for _ in range(settle):
        env.step(null)
    before = env.battery.copy()
    env.step(null)
    return float((before - env.battery).max())


def cmd_calibrate(scenario: str, capacities: list[float], episodes: int, seed: int, envs: int = 16,
                  masks: bool = False, **overrides) -> dict:
    """The battery calibration of docs/energy.md 4, one row per capacity; ``masks`` adds the mask
    table (docs/energy.md 6) at the scenario's own capacity."""
    out = {"scenario": scenario, "episodes": episodes, "envs": envs, "seed": seed, "overrides": overrides,
           "rows": [calibrate_row(scenario, c, episodes, seed, envs, **overrides) for c in capacities],
           "settled_null_drain_per_step": settled_drain(scenario, **overrides)}
    if masks:
        out["mask_depletions"] = mask_table(scenario, episodes, seed, envs, **overrides)
    return out
