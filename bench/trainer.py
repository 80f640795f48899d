"""The trainer: batched rollouts, the paper's evaluation protocol, exact resume.

The run directory (its layout, lock, log repair and checkpoints) is ``common.rundir``'s.
Re-running the same command resumes from the newest checkpoint. Rows written after that
checkpoint are cut from metrics.jsonl (they are regenerated identically); a log shorter than the
checkpoint says is never extended (its whole lines are kept, with a warning). A fresh start writes
a fresh log, and a finished run whose DONE is missing is marked done. A larger ``--steps``
continues a finished run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

import scenarios
from scenarios.navigation import ENV_VERSION
from algorithms import algorithm_config, algorithm_entry
from common import ConfigError, apply_overrides
from common.progress import Progress
from common.rundir import CHECKPOINT_FORMAT, RunDir

from .config import TrainerConfig  # re-exported: bench.trainer.TrainerConfig

__all__ = ["TrainerConfig", "resolve", "train", "RunSpec", "load_run", "evaluate_policy"]

#: Log fields that measure this machine rather than the run; everything else in metrics.jsonl is
#: fixed by the seed (the determinism and exact-resume checks compare rows without these).
TIMING_KEYS = frozenset({"wall_s", "steps_per_s", "share_sim", "share_inference", "share_update",
                         "inference_ms_per_step", "fleet_inference_ms_per_step", "eval_s"})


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

    def same_run(self, meta: dict) -> bool:
        """Does a run directory's config.json (``meta``) hold this run? The same hash, or the same
        values field by field where a field the run predates has its default value now. So adding a
        config field (with a default that keeps the old behaviour) leaves committed runs valid,
        while changing a value, or a default a run used, does not."""
        if env_version(meta) != ENV_VERSION:  # another environment's episodes: never the same run
            return False
        if algorithm_revision(meta) != algorithm_entry(self.algo)[0].revision:  # another arm's code
            return False
        if meta.get("config_hash") == self.config_hash():
            return True
        cur = self.to_json()
        if any(meta.get(k) != cur[k] for k in ("algo", "scenario", "seed")):
            return False
        defaults = {"algo_config": dataclasses.asdict(algorithm_config(self.algo)),
                    "scenario_config": dataclasses.asdict(scenarios.scenario_config(self.scenario)),
                    "trainer_config": dataclasses.asdict(TrainerConfig())}
        plain = lambda v: json.loads(json.dumps(v, default=str))  # noqa: E731  (tuples == lists, as stored)
        for section, dflt in defaults.items():
            old, new = dict(meta.get(section) or {}), cur[section]
            for k in set(old) | set(new):
                if section == "trainer_config" and k in self.NON_SEMANTIC:
                    continue
                if k not in new:
                    return False  # a field that no longer exists: not the same code's run
                if plain(old[k] if k in old else dflt.get(k)) != plain(new[k]):
                    return False
        return True


#: Run seeds lie in [0, MAX_SEED): torch's and numpy's seeds take 64 bits, the test environments add eval_seed.
MAX_SEED = 2 ** 62


def resolve(algo: str, scenario: str, seed: int, overrides: dict[str, str], device: str = "cpu") -> RunSpec:
    """Split ``--set`` overrides: ``env.X`` -> scenario, ``train.X`` -> trainer, bare -> algorithm.
    ``precision=auto`` is resolved here for ``device``, so the run records what it ran in."""
    algo_cls, _ = algorithm_entry(algo)
    scenarios.scenario_config(scenario)  # unknown scenario -> one-line error
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < MAX_SEED:
        raise ConfigError(f"seed: must be an integer in [0, 2**62), got {seed!r}")
    a_over, e_over, t_over = {}, {}, {}
    for k, v in overrides.items():
        if k.startswith("env."):
            e_over[k[4:]] = v
        elif k.startswith("train."):
            t_over[k[6:]] = v
        else:
            a_over[k] = v
    algo_cfg = algorithm_config(algo, **a_over)
    if getattr(algo_cfg, "precision", None) == "auto":
        from common.hardware import resolve_precision

        algo_cfg = dataclasses.replace(algo_cfg, precision=resolve_precision("auto", device))
    scen_fields = {f.name for f in dataclasses.fields(scenarios.scenario_config(scenario))}
    if "mask" in scen_fields:  # one setting: the scenario's mask; the algorithm supplies its default
        e_over.setdefault("mask", type(algo_cfg).default_mask)
    scen_cfg = scenarios.scenario_config(scenario, **e_over)  # validates, e.g. b_mask >= b_crit
    if getattr(algo_cfg, "use_mask", False) and getattr(scen_cfg, "mask", "off") == "off":
        raise ConfigError(f"env.mask: {algo} applies the scenario's action mask, so env.mask cannot be 'off'")
    e_over = {k: getattr(scen_cfg, k) for k in e_over}  # typed values
    trainer_cfg = apply_overrides(TrainerConfig(), t_over, "train")
    if seed + trainer_cfg.eval_seed >= 2 ** 64:  # the test environments' seed must be a valid seed too
        raise ConfigError(f"train.eval_seed: seed + eval_seed must be < 2**64, got {seed} + {trainer_cfg.eval_seed}")
    return RunSpec(algo, scenario, seed, algo_cfg, e_over, trainer_cfg)


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask, which a container or ``taskset`` may
    narrow), not the machine's count."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def torch_threads(requested: int = 0) -> int:
    """Torch threads for one training process: ``requested`` capped at the usable cores, or with
    0 (auto) the usable cores divided among ``FLEETBENCH_WORKERS`` concurrent workers (the matrix
    sets it), at least 1. More threads than cores only makes them wait for each other."""
    cores = usable_cores()
    if requested:
        return min(requested, cores)
    try:
        workers = max(1, int(os.environ.get("FLEETBENCH_WORKERS", "1")))
    except ValueError:
        workers = 1
    return max(1, cores // workers)


def env_version(meta: dict) -> int:
    """The environment version a run directory's config.json was trained on (1 before it was recorded)."""
    versions = meta.get("versions") if isinstance(meta, dict) else None
    return int(versions.get("environment", 1)) if isinstance(versions, dict) else 1


def algorithm_revision(meta: dict) -> int:
    """The revision of its algorithm's code a run (config.json) or a study (tuning.json) was made
    with (1 before it was recorded)."""
    versions = meta.get("versions") if isinstance(meta, dict) else None
    return int(versions.get("algorithm_revision", 1)) if isinstance(versions, dict) else 1


def other_env(meta: dict) -> str:
    """`` (trained on environment vK; this is vN)`` or `` (trained by revision K of ALGO ...)`` where
    that is why a run is not this one, else ''."""
    v = env_version(meta)
    if v != ENV_VERSION:
        return f" (trained on environment v{v}; this fleetbench is v{ENV_VERSION}, docs/scenarios.md)"
    try:
        cur = algorithm_entry(str(meta.get("algo")))[0].revision
    except ConfigError:
        return ""
    r = algorithm_revision(meta)
    return "" if r == cur else (f" (trained by revision {r} of {meta.get('algo')}; this fleetbench's is {cur}, "
                                "docs/algorithms.md, \"Revisions\")")


def _versions() -> dict:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for pkg in ("fleetbench", "numpy", "torch", "clarabel", "numba", "gymnasium", "pettingzoo"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    from scenarios.cbf import FAST_PATH_SOLVER

    out["barrier_qp"] = FAST_PATH_SOLVER  # absent in runs made before the dual active-set kernel
    out["environment"] = ENV_VERSION  # absent in runs on environment v1 (docs/scenarios.md, "Episode rules")
    return out


# --- evaluation -----------------------------------------------------------------------------------

def evaluate_policy(algo, env, seeds: list[int], per_episode: bool = False, progress=None) -> dict:
    """Greedy rollouts with ``algo.policy``: every test environment runs one episode from fixed seeds.
    Reports the mean of every episode metric, the return of ``algo.reward`` and the inference time
    (and with ``per_episode`` each episode's metrics and return, as lists)."""
    e = env.num_envs
    policy = algo.policy(e)
    result = env.reset(seed=seeds)
    finished = np.zeros(e, dtype=bool)
    ret = np.zeros(e)
    metrics: dict[str, np.ndarray] = {}
    t_act, n_act = 0.0, 0
    while not finished.all():
        t0 = time.perf_counter()
        actions = policy(result)
        t_act += time.perf_counter() - t0
        n_act += 1
        result = env.step(actions)
        if progress is not None:
            progress.update(n_act)
        ret += np.where(finished, 0.0, algo.reward(result.reward_terms).mean(axis=1))
        ep = result.info.get("episode")
        if ep is not None:
            new = ep["done"] & ~finished
            for k, v in ep.items():
                if k != "done":
                    metrics.setdefault(k, np.zeros(e))[new] = v[new]
            finished |= new
    # decentralised execution latency: one fleet (N robots) per call, as on the testbed
    one = _first_env(result)
    fleet_policy = algo.policy(1)
    t0 = time.perf_counter()
    for _ in range(30):
        fleet_policy(one)
    fleet_ms = 1e3 * (time.perf_counter() - t0) / 30
    out = {k: float(np.mean(v)) for k, v in metrics.items()}
    out["fleet_inference_ms_per_step"] = fleet_ms
    out["return"] = float(ret.mean())
    out["inference_ms_per_step"] = 1e3 * t_act / max(n_act, 1)  # whole batch of test envs, one RL step
    if per_episode:
        out["per_episode"] = {**{k: v.tolist() for k, v in metrics.items()}, "return": ret.tolist()}
    return out


def _first_env(result):
    """Environment 0 of a step result, as a result of one environment (mid-episode: no "done")."""
    return dataclasses.replace(result, obs=result.obs[:1], state=result.state[:1], action_mask=result.action_mask[:1],
                               info={"done": np.zeros(1, dtype=bool)})


# --- the run ---------------------------------------------------------------------------------------


def load_run(run_dir: str | Path) -> tuple[dict, Path]:
    """config.json and the newest checkpoint of a run directory (one-line errors otherwise)."""
    rd = RunDir(run_dir)
    cfg = rd.read_config()
    if cfg is None:
        raise ConfigError(f"run: {rd} is not a fleetbench run directory (no config.json)")
    ckpts = rd.checkpoints()
    if not ckpts:
        raise ConfigError(f"run: {rd} has no finished checkpoint yet")
    return cfg, ckpts[0]


def build(spec: RunSpec, device: str):
    """Environments and the algorithm for a run."""
    env = scenarios.make(spec.scenario, num_envs=spec.algo_cfg.num_envs, seed=spec.seed, **spec.env_overrides)
    algo_cls, _ = algorithm_entry(spec.algo)
    algo = algo_cls(spec.algo_cfg, env.spec, num_envs=env.num_envs, device=device, seed=spec.seed)
    return env, algo


def _open_run(spec: RunSpec, rd: RunDir) -> str:
    """The run directory's config hash; a directory holding something else is the one-line error."""
    h = spec.config_hash()
    old = rd.read_config()
    if old is not None:
        if not spec.same_run(old):
            raise ConfigError(f"run: {rd} holds a run with another config (hash {old.get('config_hash')} != {h})"
                              f"{other_env(old)}; use another --out")
        h = old.get("config_hash", h)
    elif rd.path.exists() and not rd.partial_start():
        raise ConfigError(f"run: {rd} exists and is not a fleetbench run directory; use another --out")
    return h


def _start(spec: RunSpec, rd: RunDir, h: str, env, algo, device: str, steps_per_update: int) -> dict:
    """A fresh run: config.json, an empty log, the first observation."""
    versions = dict(_versions(), algorithm_revision=algorithm_entry(spec.algo)[0].revision)
    from common.hardware import cpu_description

    rd.start(dict(spec.to_json(), config_hash=h, versions=versions, device=device, cpu=cpu_description(),
                  steps_per_update=steps_per_update))
    result = env.reset()
    algo.begin(result)
    return {"counters": {"update": 0, "env_steps": 0, "cum_depletions": 0, "cum_episodes": 0, "above": 0,
                         "wall": 0.0, "stopped_early": False},
            "result": result, "ep_return": np.zeros(env.num_envs), "last_eval": None}


def _resume(spec: RunSpec, rd: RunDir, env, algo, echo) -> dict:
    """Everything back from the newest valid checkpoint (a corrupt one is skipped with a
    warning); log rows written after it are cut."""
    ck, _ = rd.load_checkpoint(spec.scenario, env.num_agents, echo=echo)
    algo.load_state_dict(ck["algo"])
    env.set_state(ck["env"])
    rd.cut_log(ck["log_offset"], echo)
    return {"counters": ck["counters"], "result": env.current(), "ep_return": ck["ep_return"],
            "last_eval": ck["last_eval"]}


def _collect(algo, env, st: dict) -> tuple[list[dict], float, float]:
    """One rollout: act, step, observe. Returns the finished episodes' metric rows (with their
    return) and the seconds spent in the algorithm and in the simulator."""
    episodes, t_inf, t_sim = [], 0.0, 0.0
    result, ep_ret = st["result"], st["ep_return"]
    for _ in range(algo.rollout_length):
        t0 = time.perf_counter()
        actions = algo.act(result)
        t1 = time.perf_counter()
        result = env.step(actions)
        t2 = time.perf_counter()
        ep_ret += algo.observe(result).mean(axis=1)
        done = result.info["done"]
        if done.any():
            ep = result.info["episode"]
            for k in np.flatnonzero(done):
                row = {m: float(v[k]) for m, v in ep.items() if m != "done"}
                row["return"] = float(ep_ret[k])
                episodes.append(row)
            ep_ret[done] = 0.0
        st["counters"]["cum_depletions"] += int(result.cost.sum())  # cost events (navigation: depletions)
        t_inf += (t1 - t0) + (time.perf_counter() - t2)
        t_sim += t2 - t1
    st["result"] = result
    return episodes, t_inf, t_sim


def train(spec: RunSpec, steps: int, out: str | Path, device: str = "cpu", progress: bool = True,
          echo=print, stop_after: int | None = None, wait: bool = False) -> dict:
    """Train (or resume) a run to ``steps`` environment steps. Returns a summary.

    Top to bottom: open or resume the run, then per update collect a rollout, update, log,
    evaluate and checkpoint when due; finally mark it DONE. ``stop_after`` ends this invocation
    after that many updates (with a checkpoint), as a preemptible cluster job would; running the
    same command again continues exactly. The run directory is locked for the call (``wait``:
    block until another owner is done instead of failing).
    """
    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
        raise ConfigError(f"steps: must be an integer >= 1, got {steps!r}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("device: cuda requested but torch sees no CUDA device")
    torch.set_num_threads(torch_threads(spec.trainer_cfg.torch_threads))
    rd = RunDir(out)
    if rd.path.exists() and not rd.path.is_dir():
        raise ConfigError(f"out: {rd} exists and is not a directory")
    lock = rd.lock(wait)
    try:
        h = _open_run(spec, rd)
        return _train(spec, steps, rd, h, device, progress, echo, stop_after)
    finally:
        lock.close()


def _train(spec: RunSpec, steps: int, rd: RunDir, h: str, device: str, progress: bool, echo,
           stop_after: int | None) -> dict:
    tc, cfg = spec.trainer_cfg, spec.algo_cfg
    run = rd.path
    env, algo = build(spec, device)
    n, headline = env.num_agents, env.spec.headline_metrics
    steps_per_update = cfg.num_envs * algo.rollout_length
    num_updates = max(1, -(-steps // steps_per_update))
    if hasattr(algo, "set_budget"):  # plugins written against the interface before it had one
        algo.set_budget(num_updates, num_updates * steps_per_update)
    if num_updates * steps_per_update != steps:
        echo(f"steps: {steps:,} rounded up to {num_updates * steps_per_update:,} "
             f"({num_updates} update(s) of num_envs x rollout = {steps_per_update:,} env steps)")
    eval_every = max(1, int(round(num_updates * tc.eval_every)))
    eval_env = scenarios.make(spec.scenario, num_envs=tc.eval_envs, seed=spec.seed + tc.eval_seed, **spec.env_overrides)
    eval_seeds = list(eval_env.env_seeds)

    rd.drop_partial_checkpoints()
    resumed = bool(rd.checkpoints())
    if not resumed:
        st = _start(spec, rd, h, env, algo, device, steps_per_update)
    else:
        st = _resume(spec, rd, env, algo, echo)
        c = st["counters"]
        if c["update"] >= num_updates or c["stopped_early"]:
            if rd.done() is None:  # killed between the final checkpoint and DONE
                rd.mark_done(c)
                echo(f"{run}: finished at {c['env_steps']:,} steps; marked DONE")
            else:
                echo(f"{run}: already at {c['env_steps']:,} steps; nothing to do")
            return {"run": str(run), "resumed": True, **c, "last_eval": st["last_eval"]}
        echo(f"{run}: resumed at update {c['update']} ({c['env_steps']:,} env steps), "
             f"continuing to {num_updates * steps_per_update:,}")
        rd.clear_done()
    counters = st["counters"]
    tb = _tensorboard(run, echo) if tc.tensorboard else None
    log = rd.open_log()
    t_start = time.perf_counter() - counters["wall"]

    def checkpoint() -> None:
        log.flush()
        os.fsync(log.fileno())
        rd.write_checkpoint(counters["update"], {
            "format": CHECKPOINT_FORMAT, "scenario": spec.scenario, "num_agents": n, "algo_name": spec.algo,
            "config_hash": h, "algo": algo.state_dict(), "env": env.get_state(), "counters": dict(counters),
            "ep_return": st["ep_return"].copy(), "last_eval": st["last_eval"],
            "log_offset": rd.log_size()})

    if not resumed and tc.imitation_iters:  # the warm start, then a checkpoint so that a kill keeps it
        from bench.imitation import dagger

        counters["imitation_env_steps"] = dagger(spec, algo, eval_env, eval_seeds, lambda row: _log(log, row, tb), echo)
        counters["wall"] = time.perf_counter() - t_start
        checkpoint()
    bar = Progress(f"{spec.algo} {spec.scenario} seed {spec.seed}", num_updates * steps_per_update,
                   initial=counters["env_steps"], unit="step", enabled=progress)  # after it: its rate is RL's
    stop_at = counters["update"] + stop_after if stop_after else None
    while counters["update"] < num_updates and not counters["stopped_early"]:
        # collect -> update
        episodes, t_inf, t_sim = _collect(algo, env, st)
        counters["cum_episodes"] += len(episodes)
        extra = algo.after_rollout([ep["cost"] for ep in episodes])
        t3 = time.perf_counter()
        stats = algo.update(st["result"])
        t_upd = time.perf_counter() - t3
        bad = sorted(k for k, v in stats.items() if isinstance(v, float) and not np.isfinite(v))
        if bad:  # before anything of this update is logged or checkpointed: the run stays resumable
            log.close()
            raise ConfigError(f"train: update {counters['update'] + 1} produced non-finite {', '.join(bad)} "
                              f"(diverged; try a smaller lr); the run keeps its last checkpoint")
        counters["update"] += 1
        counters["env_steps"] += steps_per_update
        counters["wall"] = time.perf_counter() - t_start
        # log
        total_t = t_sim + t_inf + t_upd
        row = {"kind": "update", "update": counters["update"], "env_steps": counters["env_steps"],
               "wall_s": counters["wall"], "steps_per_s": steps_per_update / total_t,
               "share_sim": t_sim / total_t, "share_inference": t_inf / total_t, "share_update": t_upd / total_t,
               "cum_depletions": counters["cum_depletions"], "episodes": len(episodes), **stats, **extra}
        for k in headline + ("return", "cost"):
            row[f"train_{k}"] = float(np.mean([ep[k] for ep in episodes])) if episodes else None
        _log(log, row, tb)
        # evaluate
        if counters["update"] % eval_every == 0 or counters["update"] == num_updates:
            t4 = time.perf_counter()
            st["last_eval"] = evaluate_policy(algo, eval_env, eval_seeds)
            _log(log, {"kind": "eval", "update": counters["update"], "env_steps": counters["env_steps"],
                       "wall_s": counters["wall"], **st["last_eval"], "lambda": extra.get("lambda"),
                       "eval_s": time.perf_counter() - t4}, tb)
        if tc.early_stop_patience and st["last_eval"] is not None:
            above = st["last_eval"][headline[0]] > tc.early_stop_threshold
            counters["above"] = counters["above"] + 1 if above else 0
            counters["stopped_early"] = counters["above"] >= tc.early_stop_patience
        bar.update(counters["env_steps"], **_postfix(st["last_eval"], headline))
        # checkpoint
        pause = stop_at is not None and counters["update"] >= stop_at
        if (counters["update"] % tc.checkpoint_every == 0 or counters["update"] == num_updates
                or counters["stopped_early"] or pause):
            checkpoint()
        if pause and counters["update"] < num_updates:
            bar.close()
            log.close()
            echo(f"{run}: paused after update {counters['update']} (checkpoint written)")
            return {"run": str(run), "resumed": resumed, "paused": True, **counters,
                    "last_eval": st["last_eval"]}
    log.close()
    if tb is not None:
        tb.close()
    bar.update(counters["env_steps"])
    bar.close(**_postfix(st["last_eval"], headline))
    rd.mark_done(counters)
    return {"run": str(run), "resumed": resumed, **counters, "last_eval": st["last_eval"]}


def _postfix(last_eval: dict | None, headline: tuple[str, ...]) -> dict:
    """The progress display's eval part: the first two headline metrics of the last evaluation."""
    return {k: float(last_eval[k]) for k in headline[:2]} if last_eval else {}


def _tensorboard(run: Path, echo):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        echo("tensorboard not installed; logging to metrics.jsonl only")
        return None
    return SummaryWriter(str(run / "tensorboard"))


_LOG_ROWS = [0]  # rows written by this process (for the crash test hook)


def _log(f, row: dict, tb) -> None:
    line = json.dumps(row, default=float) + "\n"
    _LOG_ROWS[0] += 1
    if os.environ.get("FLEETBENCH_CRASH_DURING_LOG") == str(_LOG_ROWS[0]):  # test hook: die mid-row
        f.write(line[: len(line) // 2])
        f.flush()
        os._exit(18)
    f.write(line)
    f.flush()  # readable at once (tail -f, the matrix's progress); fsync stays at checkpoints
    if tb is not None:
        step = row["env_steps"]
        for k, v in row.items():
            if isinstance(v, (int, float)) and k not in ("env_steps",):
                tb.add_scalar(f"{row['kind']}/{k}", v, step)
