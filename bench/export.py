"""``fleetbench export`` (a policy as a Robotarium testbed submission) and ``fleetbench testbed run``."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from common import ConfigError

TEMPLATE = Path(__file__).with_name("export_template") / "main.py"
SHIM = Path(__file__).resolve().parents[1] / "scenarios" / "testbed_shim"
REQUIRED = ("main.py", "policy.npz")


def _actor_arrays(actor) -> dict[str, np.ndarray]:
    sd = {k: v.detach().double().numpy() for k, v in actor.state_dict().items()}
    return {"inp_w": sd["inp.weight"], "inp_b": sd["inp.bias"], "gru_w_ih": sd["gru.weight_ih_l0"],
            "gru_w_hh": sd["gru.weight_hh_l0"], "gru_b_ih": sd["gru.bias_ih_l0"], "gru_b_hh": sd["gru.bias_hh_l0"],
            "mid_w": sd["mid.weight"], "mid_b": sd["mid.bias"], "out_w": sd["out.weight"], "out_b": sd["out.bias"]}


def export_policy(run: str, out: str | Path, scenario: str | None = None) -> dict:
    from scenarios.energy.battery import reserve_table
    from scenarios.energy.predictor import SHIPPED_WEIGHTS, _read_npz, load_numpy_predictor
    import scenarios

    from .policy_io import load_policy

    spec, algo, ck = load_policy(run)
    if scenario is not None:
        want = scenarios.scenario_config(scenario).num_agents
        have = scenarios.scenario_config(spec.scenario, **spec.env_overrides).num_agents
        if want != have:
            raise ConfigError(f"scenario: the run was trained on {spec.scenario} (N = {have}), "
                              f"not {scenario} (N = {want})")
    env = scenarios.make(spec.scenario, num_envs=1, seed=0, **spec.env_overrides)
    c = env.config
    if c.battery == "off":
        raise ConfigError("run: trained with battery='off'; the export needs the energy model")
    weights_path = c.predictor_weights or SHIPPED_WEIGHTS
    pw = _read_npz(weights_path)
    pred = load_numpy_predictor(weights_path)
    off = pred.idle_power() if c.battery_drain == "motion" else 0.0
    reserve = reserve_table(pred, c, off).tolist() if c.mask in ("paper", "invariant") else []
    cfg = {"scenario": spec.scenario, "algo": spec.algo, "env_steps": ck["counters"]["env_steps"],
           "num_agents": c.num_agents, "horizon": c.horizon, "substeps": c.substeps, "goal_radius": c.goal_radius,
           "step_size": c.step_size, "waypoint_inset": c.waypoint_inset, "spawn_half_extent": list(c.spawn_half_extent),
           "min_spacing": c.min_spacing, "initial_battery": c.initial_battery, "capacity_J": c.capacity,
           "energy_cost_multiplier": c.energy_cost_multiplier, "b_crit": c.b_crit, "b_mask": c.b_mask,
           "mask": c.mask, "time_step": env.fleet.c.time_step, "idle_mW": pred.idle_power(),
           "battery_drain": c.battery_drain, "drain_offset_mW": off, "reserve_mWit": reserve, "filter_every": c.filter_every,
           "p_max": pred.p_max, "energy_obs": bool(spec.algo_cfg.energy_obs), "use_mask": bool(spec.algo_cfg.use_mask)}
    arrays = _actor_arrays(algo.actor)
    for i in range(4):
        arrays[f"pred_w{i}"], arrays[f"pred_b{i}"] = pw[f"w{i}"], pw[f"b{i}"]
    arrays.update(pred_in_mean=pw["in_mean"], pred_in_std=pw["in_std"], pred_out_mean=pw["out_mean"],
                  pred_out_std=pw["out_std"], config=np.array(json.dumps(cfg)))
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {out} exists and is not a directory")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        with open(tmp / "policy.npz", "wb") as f:
            np.savez(f, **arrays)
        shutil.copyfile(TEMPLATE, tmp / "main.py")
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"export": str(out), "files": sorted(p.name for p in out.iterdir()), **{k: cfg[k] for k in ("scenario", "algo", "env_steps", "mask")}}


def testbed_run(export_dir: str | Path, seed: int = 0, episodes: int = 1, timeout: float = 3600) -> dict:
    """Run the unchanged main.py against fleetbench's simulator through the rps shim."""
    d = Path(export_dir)
    missing = [f for f in REQUIRED if not (d / f).is_file()]
    if missing:
        raise ConfigError(f"export: {d} lacks {', '.join(missing)} (not a fleetbench export)")
    try:
        with np.load(d / "policy.npz", allow_pickle=False) as z:
            json.loads(str(z["config"]))
            _ = z["inp_w"], z["pred_w0"]
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(f"export: {d / 'policy.npz'} is missing or corrupted ({type(exc).__name__})") from None
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SHIM), str(root), os.environ.get("PYTHONPATH", "")]),
           "FLEETBENCH_SEED": str(seed), "FLEETBENCH_EPISODES": str(episodes)}
    p = subprocess.run([sys.executable, "main.py"], cwd=d, env=env, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise RuntimeError(f"main.py failed (exit {p.returncode}):\n{p.stderr[-2000:]}")
    lines = [ln for ln in p.stdout.strip().splitlines() if ln.startswith("{")]
    if not lines:
        raise RuntimeError(f"main.py printed no JSON line:\n{p.stdout[-2000:]}")
    return json.loads(lines[-1])
