"""The trainer: batched rollouts, the paper's evaluation protocol, run directories, exact resume.

A run directory holds::

    config.json      resolved algorithm / scenario / trainer config, package versions, config hash
    metrics.jsonl    append-only, one row per update ("kind": "update") and per evaluation ("eval")
    checkpoints/     ckpt_<update>.pt: everything needed to continue exactly (written atomically)
    DONE             written when the requested steps are reached

Re-running the same command resumes from the newest checkpoint. Rows written after that
checkpoint are cut from metrics.jsonl (they are regenerated identically). A larger ``--steps``
continues a finished run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

import scenarios
from algorithms import algorithm_config, algorithm_entry
from scenarios.registry import ConfigError, apply_overrides

from .io import atomic_write, atomic_write_text

__all__ = ["TrainerConfig", "resolve", "train", "RunSpec", "load_run", "evaluate_policy"]

CHECKPOINT_FORMAT = 1


@dataclass(frozen=True)
class TrainerConfig:
    """Trainer settings (``--set train.KEY=VALUE``)."""

    eval_every: float = 0.01  # evaluate every this fraction of the training budget (paper: 1%)
    eval_envs: int = 64  # separate greedy test environments (paper 6.2)
    eval_seed: int = 1_000_003  # test environments are seeded (seed + eval_seed), the same every evaluation
    checkpoint_every: int = 10  # updates between checkpoints (and always at the end)
    early_stop_threshold: float = 0.95
    early_stop_patience: int = 0  # > 0: stop after this many consecutive updates above the threshold (paper: 500)
    torch_threads: int = 2
    tensorboard: bool = False

    def validate(self) -> None:
        if not 0 < self.eval_every <= 1:
            raise ConfigError(f"train.eval_every: must be in (0, 1], got {self.eval_every!r}")
        for k in ("eval_envs", "checkpoint_every", "torch_threads"):
            if getattr(self, k) < 1:
                raise ConfigError(f"train.{k}: must be >= 1, got {getattr(self, k)!r}")
        if self.early_stop_patience < 0:
            raise ConfigError(f"train.early_stop_patience: must be >= 0, got {self.early_stop_patience!r}")


@dataclass
class RunSpec:
    algo: str
    scenario: str
    seed: int
    algo_cfg: Any
    env_overrides: dict
    trainer_cfg: TrainerConfig

    def to_json(self) -> dict:
        return {"algo": self.algo, "scenario": self.scenario, "seed": self.seed,
                "algo_config": dataclasses.asdict(self.algo_cfg), "env_overrides": self.env_overrides,
                "scenario_config": dataclasses.asdict(scenarios.scenario_config(self.scenario, **self.env_overrides)),
                "trainer_config": dataclasses.asdict(self.trainer_cfg)}

    #: Trainer fields that do not change what is learned or logged; a resume may change them.
    NON_SEMANTIC = ("torch_threads", "tensorboard", "checkpoint_every")

    def config_hash(self) -> str:
        d = self.to_json()
        d["trainer_config"] = {k: v for k, v in d["trainer_config"].items() if k not in self.NON_SEMANTIC}
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def resolve(algo: str, scenario: str, seed: int, overrides: dict[str, str]) -> RunSpec:
    """Split ``--set`` overrides: ``env.X`` -> scenario, ``train.X`` -> trainer, bare -> algorithm."""
    algo_cls, _ = algorithm_entry(algo)
    scenarios.scenario_config(scenario)  # unknown scenario -> one-line error
    a_over, e_over, t_over = {}, {}, {}
    for k, v in overrides.items():
        if k.startswith("env."):
            e_over[k[4:]] = v
        elif k.startswith("train."):
            t_over[k[6:]] = v
        else:
            a_over[k] = v
    algo_cfg = algorithm_config(algo, **a_over)
    e_over.setdefault("mask", algo_cfg.env_mask)
    scen_cfg = scenarios.scenario_config(scenario, **e_over)  # validates, e.g. b_mask >= b_crit
    if algo_cfg.use_mask and scen_cfg.mask == "off":
        raise ConfigError(f"env.mask: {algo} applies the simulator's action mask, so env.mask cannot be 'off'")
    e_over = {k: getattr(scen_cfg, k) for k in e_over}  # typed values
    trainer_cfg = apply_overrides(TrainerConfig(), t_over, "train")
    return RunSpec(algo, scenario, seed, algo_cfg, e_over, trainer_cfg)


def _versions() -> dict:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for pkg in ("fleetbench", "numpy", "torch", "clarabel", "numba", "gymnasium", "pettingzoo"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


# --- evaluation -----------------------------------------------------------------------------------

def evaluate_policy(algo, env, seeds: list[int], weights_fn) -> dict:
    """Greedy (argmax) rollouts: every test environment runs one episode from fixed seeds."""
    saved = (algo.h_actor, algo.h_critic, algo.h_cost)
    e, n = env.num_envs, env.num_agents
    algo.reset_hidden(e * n)
    result = env.reset(seed=seeds)
    starts = torch.ones(e * n, device=algo.device)
    finished = np.zeros(e, dtype=bool)
    ret = np.zeros(e)
    metrics: dict[str, np.ndarray] = {}
    t_act, n_act = 0.0, 0
    while not finished.all():
        t0 = time.perf_counter()
        obs, state = algo.view(result.obs, result.state)
        out = algo.act(obs, state, algo.policy_mask(result.action_mask), starts, deterministic=True)
        t_act += time.perf_counter() - t0
        n_act += 1
        result = env.step(out["actions"].cpu().numpy().reshape(e, n))
        ret += np.where(finished, 0.0, weights_fn(result.reward_terms).mean(axis=1))
        ep = result.info.get("episode")
        if ep is not None:
            new = ep["done"] & ~finished
            for k, v in ep.items():
                if k != "done":
                    metrics.setdefault(k, np.zeros(e))[new] = v[new]
            finished |= new
        starts = torch.from_numpy(np.repeat(result.info["done"], n).astype(np.float32)).to(algo.device)
    # decentralised execution latency: one fleet (N robots) per call, as on the testbed
    obs1, state1 = algo.view(result.obs[:1], result.state[:1])
    mask1 = algo.policy_mask(result.action_mask[:1])
    algo.reset_hidden(n)
    zeros = torch.zeros(n, device=algo.device)
    t0 = time.perf_counter()
    for _ in range(30):
        algo.act(obs1, state1, mask1, zeros, deterministic=True)
    fleet_ms = 1e3 * (time.perf_counter() - t0) / 30
    algo.h_actor, algo.h_critic, algo.h_cost = saved
    out = {k: float(np.mean(v)) for k, v in metrics.items()}
    out["fleet_inference_ms_per_step"] = fleet_ms
    out["return"] = float(ret.mean())
    out["cost"] = out["depletion_rate"] * n  # depletion events per episode
    out["inference_ms_per_step"] = 1e3 * t_act / max(n_act, 1)  # whole batch of test envs, one RL step
    return out


# --- the run ----------------------------------------------------------------------------------------

class _Progress:
    def __init__(self, enabled: bool, label: str):
        self.enabled = enabled and sys.stderr.isatty()
        self.label = label
        self.plain = enabled and not self.enabled

    def show(self, step: int, total: int, sps: float, last_eval: dict | None, final: bool = False) -> None:
        ev = f"  eval: goal {last_eval['goal_completion']:.0%} depl {last_eval['depletion_rate']:.1%}" if last_eval else ""
        line = f"[{self.label}] step {step:,}/{total:,}  {sps:,.0f} steps/s{ev}"
        if self.enabled:
            print("\r" + line.ljust(100), end="\n" if final else "", file=sys.stderr, flush=True)
        elif self.plain and final:
            print(line, file=sys.stderr)


def _write_checkpoint(ckpt_dir: Path, update: int, payload: dict) -> Path:
    """Atomic: temporary file, fsync, rename; older checkpoints are removed only afterwards."""
    path = ckpt_dir / f"ckpt_{update:07d}.pt"

    def w(tmp: str) -> None:
        torch.save(payload, tmp)
        if os.environ.get("FLEETBENCH_CRASH_DURING_CHECKPOINT") == str(update):  # test hook: die mid-write
            with open(tmp, "r+b") as f:
                f.truncate(os.path.getsize(tmp) // 2)
            os._exit(17)

    atomic_write(path, w)
    for old in ckpt_dir.glob("ckpt_*.pt"):
        if old != path:
            old.unlink()
    return path


def _latest_checkpoint(ckpt_dir: Path) -> Path | None:
    cks = sorted(ckpt_dir.glob("ckpt_*.pt"))
    return cks[-1] if cks else None


def _load_checkpoint(path: Path, spec: RunSpec, num_agents: int) -> dict:
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
        if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
            raise ValueError("not a fleetbench checkpoint")
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(f"checkpoint: {path} is corrupted or not a fleetbench checkpoint ({type(exc).__name__})") from None
    if ck["num_agents"] != num_agents or ck["scenario"] != spec.scenario:
        raise ConfigError(f"checkpoint: {path} is from {ck['scenario']} (N = {ck['num_agents']}), "
                          f"not {spec.scenario} (N = {num_agents})")
    return ck


def load_run(run_dir: str | Path) -> tuple[dict, Path]:
    """config.json and the newest checkpoint of a run directory (one-line errors otherwise)."""
    run_dir = Path(run_dir)
    cfg_path = run_dir / "config.json"
    if not cfg_path.is_file():
        raise ConfigError(f"run: {run_dir} is not a fleetbench run directory (no config.json)")
    try:
        cfg = json.loads(cfg_path.read_text())
    except json.JSONDecodeError:
        raise ConfigError(f"run: {cfg_path} is not valid JSON") from None
    ck = _latest_checkpoint(run_dir / "checkpoints")
    if ck is None:
        raise ConfigError(f"run: {run_dir} has no finished checkpoint yet")
    return cfg, ck


def build(spec: RunSpec, device: str):
    """Environments and the algorithm for a run."""
    cfg = spec.algo_cfg
    env = scenarios.make(spec.scenario, num_envs=cfg.num_envs, seed=spec.seed, **spec.env_overrides)
    n = env.num_agents
    algo_cls, _ = algorithm_entry(spec.algo)
    obs_dim = algo_cls.obs_dim_for(env.obs_dim, n, cfg.energy_obs)
    state_dim = algo_cls.state_dim_for(env.state_dim, n, cfg.energy_obs)
    algo = algo_cls(cfg, obs_dim, state_dim, n, scenarios.NUM_ACTIONS, device=device, seed=spec.seed)
    return env, algo


def train(spec: RunSpec, steps: int, out: str | Path, device: str = "cpu", progress: bool = True,
          echo=print, stop_after: int | None = None) -> dict:
    """Train (or resume) a run to ``steps`` environment steps. Returns a summary.

    ``stop_after`` ends this invocation after that many updates (with a checkpoint), as a
    preemptible cluster job would; running the same command again continues exactly.
    """
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("device: cuda requested but torch sees no CUDA device")
    tc, cfg = spec.trainer_cfg, spec.algo_cfg
    torch.set_num_threads(tc.torch_threads)
    run = Path(out)
    ckpt_dir = run / "checkpoints"
    metrics_path = run / "metrics.jsonl"
    cfg_path = run / "config.json"
    h = spec.config_hash()
    if cfg_path.exists():
        try:
            old = json.loads(cfg_path.read_text())
        except json.JSONDecodeError:
            raise ConfigError(f"run: {cfg_path} is not valid JSON; not touching this directory") from None
        if old.get("config_hash") != h:
            raise ConfigError(f"run: {run} holds a run with another config (hash {old.get('config_hash')} != {h}); "
                              f"use another --out")
    elif run.exists() and any(run.iterdir()):
        raise ConfigError(f"run: {run} exists and is not a fleetbench run directory; use another --out")

    env, algo = build(spec, device)
    e, n = env.num_envs, env.num_agents
    b = e * n
    steps_per_update = cfg.num_envs * cfg.rollout_steps
    num_updates = max(1, -(-steps // steps_per_update))
    eval_every = max(1, int(round(num_updates * tc.eval_every)))
    eval_env = scenarios.make(spec.scenario, num_envs=tc.eval_envs, seed=spec.seed + tc.eval_seed, **spec.env_overrides)
    eval_seeds = list(eval_env.env_seeds)
    spec_horizon = env.config.horizon

    # fresh start or resume
    counters = {"update": 0, "env_steps": 0, "cum_depletions": 0, "cum_episodes": 0, "above": 0, "wall": 0.0,
                "stopped_early": False}
    for stale in ckpt_dir.glob(".ckpt_*"):  # a write that was killed half-way: never renamed, never read
        stale.unlink()
    ckpt = _latest_checkpoint(ckpt_dir)
    if ckpt is not None:
        ck = _load_checkpoint(ckpt, spec, n)
        algo.load_state_dict(ck["algo"])
        env.set_state(ck["env"])
        counters = ck["counters"]
        starts_np, ep_ret, last_eval = ck["starts"], ck["ep_return"], ck["last_eval"]
        with open(metrics_path, "r+b") as f:  # cut rows written after the checkpoint
            f.truncate(ck["log_offset"])
        result = env.current()
        if counters["update"] >= num_updates or counters["stopped_early"]:
            echo(f"{run}: already at {counters['env_steps']:,} steps; nothing to do")
            return {"run": str(run), "resumed": True, **counters, "last_eval": last_eval}
        echo(f"{run}: resumed at update {counters['update']} ({counters['env_steps']:,} env steps), "
             f"continuing to {num_updates * steps_per_update:,}")
        (run / "DONE").unlink(missing_ok=True)
    else:
        run.mkdir(parents=True, exist_ok=True)
        ckpt_dir.mkdir(exist_ok=True)
        meta = dict(spec.to_json(), config_hash=h, versions=_versions(), device=device,
                    steps_per_update=steps_per_update)
        atomic_write_text(cfg_path, json.dumps(meta, indent=2, default=str) + "\n")
        metrics_path.touch()
        algo.reset_hidden(b)
        result = env.reset()
        starts_np = np.ones(e, dtype=bool)
        ep_ret = np.zeros(e)
        last_eval = None
    tb = None
    if tc.tensorboard:
        try:
            from torch.utils.tensorboard import SummaryWriter

            tb = SummaryWriter(str(run / "tensorboard"))
        except ImportError:
            echo("tensorboard not installed; logging to metrics.jsonl only")

    bar = _Progress(progress, f"{spec.algo} {spec.scenario} seed {spec.seed}")
    log = open(metrics_path, "a")
    weights = cfg.weights()

    def weighted(terms):
        return sum(w * terms[k] for k, w in weights.items() if w)

    t_start = time.perf_counter() - counters["wall"]
    stop_at = counters["update"] + stop_after if stop_after else None
    while counters["update"] < num_updates and not counters["stopped_early"]:
        t_sim = t_inf = 0.0
        buf = algo_buffer(algo, cfg.rollout_steps, b)
        episodes = []
        for _ in range(cfg.rollout_steps):
            t0 = time.perf_counter()
            obs, state = algo.view(result.obs, result.state)
            starts = torch.from_numpy(np.repeat(starts_np, n).astype(np.float32)).to(algo.device)
            mask_np = result.action_mask
            out = algo.act(obs, state, algo.policy_mask(mask_np), starts)
            t1 = time.perf_counter()
            result = env.step(out["actions"].cpu().numpy().reshape(e, n))
            t2 = time.perf_counter()
            rew = algo.reward(result.reward_terms)
            info = result.info
            done = info["done"]
            boot = torch.zeros(b, device=algo.device)
            cboot = torch.zeros(b, device=algo.device)
            if result.truncated.any():
                _, fstate = algo.view(info["final_obs"], info["final_state"])
                v, c = algo.values_of(fstate)
                tr = torch.from_numpy(np.repeat(result.truncated, n)).to(algo.device)
                boot = torch.where(tr, v, boot)
                if c is not None:
                    cboot = torch.where(tr, c, cboot)
            if result.terminated.any():
                tv = algo.terminal_value(result.reward_terms, spec_horizon - info["episode"]["length"])
                term = torch.from_numpy(np.repeat(result.terminated, n)).to(algo.device)
                boot = torch.where(term, torch.from_numpy(tv.reshape(b)).to(algo.device), boot)
            ep_ret += rew.mean(axis=1)
            if done.any():
                ep = info["episode"]
                for k in np.flatnonzero(done):
                    row = {m: float(v[k]) for m, v in ep.items() if m != "done"}
                    row["return"] = float(ep_ret[k])
                    row["cost"] = row["depletion_rate"] * n
                    episodes.append(row)
                ep_ret[done] = 0.0
            counters["cum_depletions"] += int(info["depletion_events"].sum())
            buf.add(obs=obs, state=state, mask=torch.from_numpy(mask_np.reshape(b, -1)).to(algo.device),
                    starts=starts, h_actor=out["h_actor"], h_critic=out["h_critic"], actions=out["actions"],
                    logp=out["logp"], values=out["values"], rewards=torch.from_numpy(rew.reshape(b)).to(algo.device),
                    terminated=torch.from_numpy(np.repeat(result.terminated, n).astype(np.float32)).to(algo.device),
                    truncated=torch.from_numpy(np.repeat(result.truncated, n).astype(np.float32)).to(algo.device),
                    boot=boot, costs=torch.from_numpy(result.cost.reshape(b).astype(np.float32)).to(algo.device),
                    cost_values=out.get("cost_values", torch.zeros(b)), cost_boot=cboot,
                    h_cost=out.get("h_cost", torch.zeros(b, cfg.hidden)))
            starts_np = done.copy()
            t_inf += t1 - t0
            t_sim += t2 - t1
        # value of the state after the rollout (for episodes still running)
        obs, state = algo.view(result.obs, result.state)
        keep = torch.from_numpy(1.0 - np.repeat(starts_np, n).astype(np.float32)).to(algo.device)[:, None]
        h_c, h_k = algo.h_critic, algo.h_cost
        algo.h_critic = algo.h_critic * keep
        if algo.uses_cost:
            algo.h_cost = algo.h_cost * keep
        last_v, last_c = algo.values_of(state)
        algo.h_critic, algo.h_cost = h_c, h_k
        counters["cum_episodes"] += len(episodes)
        extra = algo.after_rollout([ep["cost"] for ep in episodes])
        t3 = time.perf_counter()
        stats = algo.update(buf, last_v, last_c)
        t_upd = time.perf_counter() - t3
        counters["update"] += 1
        counters["env_steps"] += steps_per_update
        counters["wall"] = time.perf_counter() - t_start
        total_t = t_sim + t_inf + t_upd
        row = {"kind": "update", "update": counters["update"], "env_steps": counters["env_steps"],
               "wall_s": counters["wall"], "steps_per_s": steps_per_update / total_t,
               "share_sim": t_sim / total_t, "share_inference": t_inf / total_t, "share_update": t_upd / total_t,
               "cum_depletions": counters["cum_depletions"], "episodes": len(episodes), **stats, **extra}
        for k in ("goal_completion", "depletion_rate", "mean_battery", "battery_variance", "readiness", "return", "cost"):
            row[f"train_{k}"] = float(np.mean([ep[k] for ep in episodes])) if episodes else None
        _log(log, row, tb)
        if counters["update"] % eval_every == 0 or counters["update"] == num_updates:
            last_eval = evaluate_policy(algo, eval_env, eval_seeds, weighted)
            _log(log, {"kind": "eval", "update": counters["update"], "env_steps": counters["env_steps"],
                       "wall_s": counters["wall"], **last_eval, "lambda": extra.get("lambda")}, tb)
        if tc.early_stop_patience and last_eval is not None:
            counters["above"] = counters["above"] + 1 if last_eval["goal_completion"] > tc.early_stop_threshold else 0
            counters["stopped_early"] = counters["above"] >= tc.early_stop_patience
        bar.show(counters["env_steps"], num_updates * steps_per_update, row["steps_per_s"], last_eval)
        pause = stop_at is not None and counters["update"] >= stop_at
        if (counters["update"] % tc.checkpoint_every == 0 or counters["update"] == num_updates
                or counters["stopped_early"] or pause):
            log.flush()
            os.fsync(log.fileno())
            _write_checkpoint(ckpt_dir, counters["update"], {
                "format": CHECKPOINT_FORMAT, "scenario": spec.scenario, "num_agents": n, "algo_name": spec.algo,
                "config_hash": h, "algo": algo.state_dict(), "env": env.get_state(), "counters": dict(counters),
                "starts": starts_np, "ep_return": ep_ret.copy(), "last_eval": last_eval,
                "log_offset": os.path.getsize(metrics_path)})
        if pause and counters["update"] < num_updates:
            log.close()
            echo(f"{run}: paused after update {counters['update']} (checkpoint written)")
            return {"run": str(run), "resumed": ckpt is not None, "paused": True, **counters, "last_eval": last_eval}
    log.close()
    if tb is not None:
        tb.close()
    bar.show(counters["env_steps"], num_updates * steps_per_update, counters["env_steps"] / max(counters["wall"], 1e-9),
             last_eval, final=True)
    atomic_write_text(run / "DONE", json.dumps({"env_steps": counters["env_steps"], "updates": counters["update"],
                                                "stopped_early": counters["stopped_early"]}) + "\n")
    return {"run": str(run), "resumed": ckpt is not None, **counters, "last_eval": last_eval}


def algo_buffer(algo, t: int, b: int):
    from algorithms.core import RolloutBuffer

    return RolloutBuffer.allocate(t, b, algo.obs_dim, algo.state_dim, algo.num_actions, algo.cfg.hidden, algo.device)


def _log(f, row: dict, tb) -> None:
    f.write(json.dumps(row, default=float) + "\n")
    if tb is not None:
        step = row["env_steps"]
        for k, v in row.items():
            if isinstance(v, (int, float)) and k not in ("env_steps",):
                tb.add_scalar(f"{row['kind']}/{k}", v, step)
