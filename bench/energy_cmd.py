"""``fleetbench energy telemetry | train | eval``: reproducible from a seed."""

from __future__ import annotations

import json
from dataclasses import asdict
import numpy as np

from scenarios.energy import TRIALS, evaluate, features_from_telemetry, generate_telemetry, load_telemetry
from scenarios.energy.predictor import (SHIPPED_WEIGHTS, NumpyPredictor, TrainConfig, latency_us,
                                        load_numpy_predictor, save_predictor, train_predictor)

#: Evaluation sets are generated with seeds the training set never uses.
HELDOUT_SEED, ZERO_SHOT_SEED = 10_001, 20_002


def cmd_telemetry(out: str, seed: int, robots: int, samples: int) -> dict:
    from scenarios.energy import write_telemetry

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

        from scenarios.energy import load_predictor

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


def _episodes(env, policy, episodes: int) -> list[dict]:
    """Metrics of the first ``episodes`` episodes that end under ``policy(env, action_mask)``."""
    result = env.reset()
    done_eps: list[dict] = []
    while len(done_eps) < episodes:
        result = env.step(policy(env, result.action_mask))
        if "episode" in result.info:
            ep = result.info["episode"]
            for e in np.flatnonzero(ep["done"]):
                done_eps.append({k: float(v[e]) for k, v in ep.items() if k != "done"})
    return done_eps[:episodes]


def cmd_sim2real(scenario: str, episodes: int, seed: int, envs: int = 8) -> dict:
    """Paper 4.3 / 6.4 in simulation: the battery follows the physical model's measured power while
    the mask keeps using the predictor; reports the predictor's R^2 against the measurements."""
    import scenarios
    from scenarios.policies import GoToGoal

    env = scenarios.make(scenario, num_envs=envs, seed=seed, battery="measured", mask="paper")
    done_eps = _episodes(env, GoToGoal(seed=seed), episodes)
    agg = {k: float(np.mean([d[k] for d in done_eps])) for k in done_eps[0]}
    return {"scenario": scenario, "episodes": episodes, "robot_trials": episodes * env.num_agents,
            "goal_completion": agg["goal_completion"], "depletion_events": int(round(agg["depletion_rate"] * env.num_agents * episodes)),
            "mean_final_battery": agg["mean_battery"], "predictor_r2_vs_measured": env._battery.predictor_r2()}


def cmd_calibrate(scenario: str, capacities: list[float], episodes: int, seed: int, envs: int = 16) -> dict:
    """The battery calibration of docs/energy.md 4: per capacity, a uniformly random policy (how much
    of the fleet it depletes) and the scripted go-to-goal policy (final battery, depletion), mask off."""
    import scenarios
    from scenarios.policies import GoToGoal, random_actions

    rows = []
    for cap in capacities:
        rng = np.random.default_rng(seed)
        env = scenarios.make(scenario, num_envs=envs, seed=seed, mask="off", capacity_J=cap)
        rand = _episodes(env, lambda env, m: random_actions(rng, m), episodes)
        env = scenarios.make(scenario, num_envs=envs, seed=seed, mask="off", capacity_J=cap)
        gtg = _episodes(env, GoToGoal(seed=seed), episodes)
        mean = lambda eps, k: float(np.mean([d[k] for d in eps]))  # noqa: E731
        rows.append({"capacity_J": cap,
                     "random_depletion_rate": mean(rand, "depletion_rate"),
                     "random_max_depletion_rate": float(max(d["depletion_rate"] for d in rand)),
                     "go_to_goal_mean_battery": mean(gtg, "mean_battery"),
                     "go_to_goal_depletion_events": int(round(sum(d["depletion_rate"] for d in gtg) * env.num_agents)),
                     "go_to_goal_goal_completion": mean(gtg, "goal_completion"),
                     "go_to_goal_mean_length": mean(gtg, "length")})
    return {"scenario": scenario, "episodes": episodes, "envs": envs, "seed": seed, "rows": rows}
