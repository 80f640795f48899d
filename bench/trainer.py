"""The trainer: batched rollouts, the paper's evaluation protocol, run directories, exact resume.

A run directory holds::

    config.json      resolved algorithm / scenario / trainer config, package versions, config hash
    metrics.jsonl    append-only, one row per update ("kind": "update") and per evaluation ("eval")
    checkpoints/     ckpt_<update>.pt: everything needed to continue exactly (written atomically)
    DONE             written when the requested steps are reached
    .lock            held (flock) by the one process training in it; the kernel releases it on exit

Re-running the same command resumes from the newest checkpoint. Rows written after that
checkpoint are cut from metrics.jsonl (they are regenerated identically); a log shorter than the
checkpoint says is never extended (its whole lines are kept, with a warning). A fresh start writes
a fresh log, and a finished run whose DONE is missing is marked done. A larger ``--steps``
continues a finished run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import pickle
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

from common import atomic_write, atomic_write_text

__all__ = ["TrainerConfig", "resolve", "train", "RunSpec", "load_run", "evaluate_policy"]

CHECKPOINT_FORMAT = 1

#: Log fields that measure this machine rather than the run; everything else in metrics.jsonl is
#: fixed by the seed (the determinism and exact-resume checks compare rows without these).
TIMING_KEYS = frozenset({"wall_s", "steps_per_s", "share_sim", "share_inference", "share_update",
                         "inference_ms_per_step", "fleet_inference_ms_per_step", "eval_s"})


@dataclass(frozen=True)
class TrainerConfig:
    """Trainer settings (``--set train.KEY=VALUE``)."""

    eval_every: float = 0.01  # evaluate every this fraction of the training budget (paper: 1%)
    eval_envs: int = 64  # separate greedy test environments (paper 6.2)
    eval_seed: int = 1_000_003  # test environments are seeded (seed + eval_seed), the same every evaluation
    checkpoint_every: int = 10  # updates between checkpoints (and always at the end)
    early_stop_threshold: float = 0.95
    early_stop_patience: int = 0  # > 0: stop after this many consecutive updates above the threshold (paper: 500)
    # 0 = auto: the cores this process may use (os.sched_getaffinity) shared among the matrix's
    # concurrent workers (FLEETBENCH_WORKERS), at least 1; an explicit value is capped at the cores
    torch_threads: int = 0
    tensorboard: bool = False
    # warm start (bench/imitation.py): DAgger iterations of the scenario's scripted policy into the
    # actor before the RL phase; 0 = none. The teacher's env steps are logged, not counted in the budget.
    imitation_iters: int = 0
    imitation_rollouts: int = 4  # rollouts of num_envs x rollout_steps env steps per iteration
    imitation_minibatches: int = 100  # Adam steps per iteration, on sequences drawn from all data so far
    imitation_batch: int = 64  # sequences (of rollout_steps steps) per minibatch
    imitation_lr: float = 1e-3

    def validate(self) -> None:
        if not 0 < self.eval_every <= 1:
            raise ConfigError(f"train.eval_every: must be in (0, 1], got {self.eval_every!r}")
        for k in ("eval_envs", "checkpoint_every"):
            if getattr(self, k) < 1:
                raise ConfigError(f"train.{k}: must be >= 1, got {getattr(self, k)!r}")
        if self.torch_threads < 0:
            raise ConfigError(f"train.torch_threads: must be >= 0 (0 = auto), got {self.torch_threads!r}")
        if self.eval_seed < 0:
            raise ConfigError(f"train.eval_seed: must be >= 0, got {self.eval_seed!r}")
        if not 0 < self.early_stop_threshold <= 1:
            raise ConfigError(f"train.early_stop_threshold: must be in (0, 1], got {self.early_stop_threshold!r}")
        if self.early_stop_patience < 0:
            raise ConfigError(f"train.early_stop_patience: must be >= 0, got {self.early_stop_patience!r}")
        if self.imitation_iters < 0:
            raise ConfigError(f"train.imitation_iters: must be >= 0, got {self.imitation_iters!r}")
        for k in ("imitation_rollouts", "imitation_minibatches", "imitation_batch"):
            if getattr(self, k) < 1:
                raise ConfigError(f"train.{k}: must be >= 1, got {getattr(self, k)!r}")
        if not self.imitation_lr > 0:
            raise ConfigError(f"train.imitation_lr: must be > 0, got {self.imitation_lr!r}")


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


def other_env(meta: dict) -> str:
    """`` (trained on environment vK; this is vN)`` where that is why a run is not this one, else ''."""
    v = env_version(meta)
    return "" if v == ENV_VERSION else f" (trained on environment v{v}; this fleetbench is v{ENV_VERSION}, docs/scenarios.md)"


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


# --- the run ----------------------------------------------------------------------------------------

#: A checkpoint file is this line, the SHA-256 of the torch payload that follows, a newline, the payload.
CHECKPOINT_MAGIC = b"fleetbench-checkpoint sha256 "
KEEP_CHECKPOINTS = 2


_NDARRAY = "__ndarray__"


def _to_plain(obj):
    """numpy arrays -> tagged tensors, numpy scalars -> Python numbers: what ``torch.load(...,
    weights_only=True)`` accepts, so loading a checkpoint never runs pickled code."""
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise TypeError("a checkpoint cannot hold object arrays")
        return {_NDARRAY: torch.from_numpy(np.ascontiguousarray(obj).copy())}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_to_plain(v) for v in obj)
    return obj


def _from_plain(obj):
    if isinstance(obj, dict):
        if len(obj) == 1 and _NDARRAY in obj:
            return obj[_NDARRAY].numpy()
        return {k: _from_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_from_plain(v) for v in obj)
    return obj


def checkpoint_bytes(payload: dict) -> bytes:
    """A checkpoint file's bytes: the magic line with the SHA-256 of the torch payload, then the
    payload (tensors and plain types only)."""
    buf = io.BytesIO()
    torch.save(_to_plain(payload), buf)
    blob = buf.getvalue()
    return CHECKPOINT_MAGIC + hashlib.sha256(blob).hexdigest().encode() + b"\n" + blob


def _write_checkpoint(ckpt_dir: Path, update: int, payload: dict) -> Path:
    """Atomic (temporary file, fsync, rename) and checksummed; the newest two are kept, so one bad
    checkpoint never loses the run."""
    path = ckpt_dir / f"ckpt_{update:07d}.pt"
    data = checkpoint_bytes(payload)

    def w(tmp: str) -> None:
        with open(tmp, "wb") as f:
            f.write(data)
        if os.environ.get("FLEETBENCH_CRASH_DURING_CHECKPOINT") == str(update):  # test hook: die mid-write
            with open(tmp, "r+b") as f:
                f.truncate(os.path.getsize(tmp) // 2)
            os._exit(17)

    atomic_write(path, w)
    for old in _checkpoints(ckpt_dir)[KEEP_CHECKPOINTS:]:
        old.unlink()
    return path


def _checkpoints(ckpt_dir: Path) -> list[Path]:
    """Finished checkpoints, newest first."""
    return sorted(ckpt_dir.glob("ckpt_*.pt"), reverse=True)


def _latest_checkpoint(ckpt_dir: Path) -> Path | None:
    cks = _checkpoints(ckpt_dir)
    return cks[0] if cks else None


def _read_checkpoint(path: Path) -> dict:
    """The payload of a checkpoint file, its checksum verified, loaded with ``weights_only=True``
    (tensors and plain types: a checkpoint from someone else's run directory cannot run code).
    A file from before checksums loads only if it holds nothing but tensors and plain types."""
    raw = path.read_bytes()
    if raw.startswith(CHECKPOINT_MAGIC):
        head, _, blob = raw.partition(b"\n")
        if hashlib.sha256(blob).hexdigest().encode() != head[len(CHECKPOINT_MAGIC):]:
            raise ValueError("its contents do not match its checksum")
        raw = blob
    try:
        return _from_plain(torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True))
    except pickle.UnpicklingError:
        raise ValueError("it holds pickled objects other than tensors and plain types, which weights-only "
                         "loading refuses (a file from an older fleetbench: `python -m bench.policy_io upgrade RUN` "
                         "converts a run you trust)") from None


def _load_checkpoint(path: Path, spec: RunSpec, num_agents: int) -> dict:
    try:
        ck = _read_checkpoint(path)
        if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
            raise ValueError("not a fleetbench checkpoint")
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(f"checkpoint: {path} is corrupted or not a fleetbench checkpoint ({exc})") from None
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
    env = scenarios.make(spec.scenario, num_envs=spec.algo_cfg.num_envs, seed=spec.seed, **spec.env_overrides)
    algo_cls, _ = algorithm_entry(spec.algo)
    algo = algo_cls(spec.algo_cfg, env.spec, num_envs=env.num_envs, device=device, seed=spec.seed)
    return env, algo


def _open_run(spec: RunSpec, run: Path) -> str:
    """The run directory's config hash; a directory holding something else is the one-line error."""
    h = spec.config_hash()
    cfg_path = run / "config.json"
    if cfg_path.exists():
        try:
            old = json.loads(cfg_path.read_text())
        except json.JSONDecodeError:
            raise ConfigError(f"run: {cfg_path} is not valid JSON; not touching this directory") from None
        if not spec.same_run(old):
            raise ConfigError(f"run: {run} holds a run with another config (hash {old.get('config_hash')} != {h})"
                              f"{other_env(old)}; use another --out")
        h = old.get("config_hash", h)
    elif run.exists() and not _partial_start(run):
        raise ConfigError(f"run: {run} exists and is not a fleetbench run directory; use another --out")
    return h


LOCK_NAME = ".lock"
#: What a run directory holds that fleetbench writes (the names a symlink may not take).
RUN_ENTRIES = (LOCK_NAME, "config.json", "metrics.jsonl", "DONE", "checkpoints", "tensorboard")


def _partial_start(run: Path) -> bool:
    """A start killed before its config.json landed (or an empty directory): only the lock, an
    empty log and a checkpoints folder without a checkpoint. Safe to start again from scratch."""
    for p in run.iterdir():
        if p.name == LOCK_NAME:
            continue
        if p.name == "metrics.jsonl" and p.is_file() and p.stat().st_size == 0:
            continue
        if p.name == "checkpoints" and p.is_dir() and all(q.name.startswith(".ckpt_") for q in p.iterdir()):
            continue
        return False
    return True


def refuse_links(run: Path) -> None:
    """The one-line error if anything fleetbench writes in ``run`` is a symbolic link: writing
    through it would change the file it points to (a copied or untrusted run directory)."""
    names = [run / n for n in RUN_ENTRIES]
    ck = run / "checkpoints"
    if ck.is_dir() and not ck.is_symlink():
        names += sorted(ck.iterdir())
    for p in names:
        if p.is_symlink():
            raise ConfigError(f"run: {p} is a symbolic link; fleetbench writes only regular files in a run "
                              "directory (replace the link with a copy of its file)")


def _lock(run: Path, wait: bool):
    """An exclusive lock on the run directory for this process's lifetime (released on exit,
    also when the owner dies: the kernel drops flock locks with the process). Returns the open
    lock file; a second owner gets the one-line error, or waits with ``wait``."""
    import fcntl

    run.mkdir(parents=True, exist_ok=True)
    refuse_links(run)
    try:  # O_NOFOLLOW: a link planted after the check is not followed either
        f = os.fdopen(os.open(run / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW, 0o666), "a+")
    except OSError as exc:
        raise ConfigError(f"run: cannot open {run / LOCK_NAME} ({exc.strerror})") from None
    try:
        fcntl.flock(f, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
    except BlockingIOError:
        f.seek(0)
        owner = f.read().strip() or "another process"
        f.close()
        raise ConfigError(f"run: {run} is in use by {owner}; wait for it (--wait) or use another --out") from None
    f.seek(0)
    f.truncate()
    f.write(f"pid {os.getpid()}")
    f.flush()
    return f


def _start(spec: RunSpec, run: Path, h: str, env, algo, device: str, steps_per_update: int) -> dict:
    """A fresh run: config.json, an empty log, the first observation."""
    run.mkdir(parents=True, exist_ok=True)
    (run / "checkpoints").mkdir(exist_ok=True)
    meta = dict(spec.to_json(), config_hash=h, versions=_versions(), device=device, steps_per_update=steps_per_update)
    atomic_write_text(run / "config.json", json.dumps(meta, indent=2, default=str) + "\n")
    open(run / "metrics.jsonl", "w").close()  # a fresh start writes a fresh log (a killed first run left rows)
    result = env.reset()
    algo.begin(result)
    return {"counters": {"update": 0, "env_steps": 0, "cum_depletions": 0, "cum_episodes": 0, "above": 0,
                         "wall": 0.0, "stopped_early": False},
            "result": result, "ep_return": np.zeros(env.num_envs), "last_eval": None}


def _resume(spec: RunSpec, run: Path, ckpts: list[Path], env, algo, echo) -> dict:
    """Everything back from the newest valid checkpoint (a corrupt one is skipped with a
    warning); log rows written after it are cut."""
    for k, path in enumerate(ckpts):
        try:
            ck = _load_checkpoint(path, spec, env.num_agents)
            break
        except ConfigError as exc:
            if k == len(ckpts) - 1:
                raise ConfigError(f"run: {run} has no valid checkpoint left ({exc})") from None
            echo(f"warning: {exc}; falling back to {ckpts[k + 1].name}")
    algo.load_state_dict(ck["algo"])
    env.set_state(ck["env"])
    _cut_log(run / "metrics.jsonl", ck["log_offset"], echo)
    return {"counters": ck["counters"], "result": env.current(), "ep_return": ck["ep_return"],
            "last_eval": ck["last_eval"]}


def _cut_log(path: Path, offset: int, echo) -> None:
    """Cut the log back to the checkpoint's byte length. Never extend it: a log that lost bytes the
    checkpoint had keeps its whole lines (a torn last line is dropped) and a warning says so."""
    if not path.exists():
        echo(f"warning: {path} is missing; its rows up to the checkpoint are lost, continuing with a new log")
        path.touch()
        return
    size = path.stat().st_size
    with open(path, "r+b") as f:
        if size >= offset:
            f.truncate(offset)
            return
        data = f.read()
        keep = data.rfind(b"\n") + 1
        f.truncate(keep)
    echo(f"warning: {path} holds {size} of the checkpoint's {offset} bytes; kept its {keep} bytes of whole "
         f"lines, the rows in between are lost")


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
    run = Path(out)
    if run.exists() and not run.is_dir():
        raise ConfigError(f"out: {run} exists and is not a directory")
    lock = _lock(run, wait)
    try:
        h = _open_run(spec, run)
        return _train(spec, steps, run, h, device, progress, echo, stop_after)
    finally:
        lock.close()


def _train(spec: RunSpec, steps: int, run: Path, h: str, device: str, progress: bool, echo,
           stop_after: int | None) -> dict:
    tc, cfg = spec.trainer_cfg, spec.algo_cfg
    ckpt_dir, metrics_path = run / "checkpoints", run / "metrics.jsonl"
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

    for stale in ckpt_dir.glob(".ckpt_*"):  # a write that was killed half-way: never renamed, never read
        stale.unlink()
    ckpts = _checkpoints(ckpt_dir)
    ckpt = ckpts[0] if ckpts else None
    if ckpt is None:
        st = _start(spec, run, h, env, algo, device, steps_per_update)
    else:
        st = _resume(spec, run, ckpts, env, algo, echo)
        c = st["counters"]
        if c["update"] >= num_updates or c["stopped_early"]:
            if not (run / "DONE").exists():  # killed between the final checkpoint and DONE
                _mark_done(run, c)
                echo(f"{run}: finished at {c['env_steps']:,} steps; marked DONE")
            else:
                echo(f"{run}: already at {c['env_steps']:,} steps; nothing to do")
            return {"run": str(run), "resumed": True, **c, "last_eval": st["last_eval"]}
        echo(f"{run}: resumed at update {c['update']} ({c['env_steps']:,} env steps), "
             f"continuing to {num_updates * steps_per_update:,}")
        (run / "DONE").unlink(missing_ok=True)
    counters = st["counters"]
    tb = _tensorboard(run, echo) if tc.tensorboard else None
    log = open(metrics_path, "a")
    t_start = time.perf_counter() - counters["wall"]

    def checkpoint() -> None:
        log.flush()
        os.fsync(log.fileno())
        _write_checkpoint(ckpt_dir, counters["update"], {
            "format": CHECKPOINT_FORMAT, "scenario": spec.scenario, "num_agents": n, "algo_name": spec.algo,
            "config_hash": h, "algo": algo.state_dict(), "env": env.get_state(), "counters": dict(counters),
            "ep_return": st["ep_return"].copy(), "last_eval": st["last_eval"],
            "log_offset": os.path.getsize(metrics_path)})

    if ckpt is None and tc.imitation_iters:  # the warm start, then a checkpoint so that a kill keeps it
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
            return {"run": str(run), "resumed": ckpt is not None, "paused": True, **counters,
                    "last_eval": st["last_eval"]}
    log.close()
    if tb is not None:
        tb.close()
    bar.update(counters["env_steps"])
    bar.close(**_postfix(st["last_eval"], headline))
    _mark_done(run, counters)
    return {"run": str(run), "resumed": ckpt is not None, **counters, "last_eval": st["last_eval"]}


def _postfix(last_eval: dict | None, headline: tuple[str, ...]) -> dict:
    """The progress display's eval part: the first two headline metrics of the last evaluation."""
    return {k: float(last_eval[k]) for k in headline[:2]} if last_eval else {}


def _mark_done(run: Path, counters: dict) -> None:
    atomic_write_text(run / "DONE", json.dumps({"env_steps": counters["env_steps"], "updates": counters["update"],
                                                "stopped_early": counters["stopped_early"]}) + "\n")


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
