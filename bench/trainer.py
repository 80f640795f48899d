"""The training loop: batched rollouts, updates, evaluations when due, checkpoints, exact resume.

What a run is (its spec and hash) is ``bench.identity``'s, the evaluation protocol
``bench.evaluation``'s and the thread policy ``common.hardware``'s. The run directory (its layout, lock, log repair and checkpoints) is ``common.rundir``'s.
Re-running the same command resumes from the newest checkpoint. Rows written after that
checkpoint are cut from metrics.jsonl (they are regenerated identically); a log shorter than the
checkpoint says is never extended (its whole lines are kept, with a warning). A fresh start writes
a fresh log, and a finished run whose DONE is missing is marked done. A larger ``--steps``
continues a finished run.
"""

from __future__ import annotations

import importlib.util
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from fleetbench import scenarios
from fleetbench.algorithms import algorithm_entry
from fleetbench.common import ConfigError, files
from fleetbench.common.hardware import cpu_description, keep_freed_memory, torch_threads
from fleetbench.common.progress import Progress
from fleetbench.common.rundir import CHECKPOINT_FORMAT, RunDir, training_payload_problem

from .evaluation import evaluate_policy
from .identity import RunSpec, other_env, versions
from .imitation import dagger

__all__ = ["train", "build", "TIMING_KEYS"]

#: Log fields that measure this machine rather than the run; everything else in metrics.jsonl is
#: fixed by the seed (the determinism and exact-resume checks compare rows without these).
TIMING_KEYS = frozenset({"wall_s", "steps_per_s", "share_sim", "share_inference", "share_update",
                         "inference_ms_per_step", "fleet_inference_ms_per_step", "eval_s"})


def build(spec: RunSpec, device: str):
    """Environments and the algorithm for a run."""
    env = scenarios.make(spec.scenario, num_envs=spec.algo_cfg.num_envs, seed=spec.seed, **spec.env_overrides)
    algo_cls, _ = algorithm_entry(spec.algo)
    algo = algo_cls(spec.algo_cfg, env.spec, num_envs=env.num_envs, device=device, seed=spec.seed)
    return env, algo


def _first_line(exc: BaseException) -> str:
    """An exception's message cut to one short line (the one-line error quotes it)."""
    return (str(exc).splitlines() or [""])[0][:120]


#: The training process before its run allocates anything (torch, numpy, the simulator's
#: compiled kernels): 520 MB measured as peak RSS of the smallest run.
PROCESS_BYTES = 520 * 2**20


def memory_need(spec: RunSpec, env_spec) -> int:
    """About how many bytes a run holds at its peak (fp32): the rollout (observation, state, masks,
    scalars and chunk-start hidden states per agent step), the update's minibatch activations and
    gradients (a recurrent actor and critic, a cost critic where the arm has one), the networks with
    their gradients and Adam moments, and the training and test environments. An upper estimate for
    the built-in recurrent arms, checked before anything is allocated."""
    cfg, tc = spec.algo_cfg, spec.trainer_cfg
    n, hidden = env_spec.num_agents, getattr(cfg, "hidden", 256)
    e, t = getattr(cfg, "num_envs", 16), getattr(cfg, "rollout_steps", env_spec.horizon)
    chunk = max(1, getattr(cfg, "chunk_length", t))
    nets = 3 if cfg.traits().uses_cost else 2
    width = env_spec.obs_dim + env_spec.state_dim + 2 * env_spec.num_actions + 16 + nets * hidden / chunk
    rollout = t * e * n * width
    # measured (peak RSS, N = 14, 2-core AMD EPYC): about 17 x hidden floats per agent step of the
    # whole rollout, whatever the minibatch count; 18 here keeps the estimate above the measure
    update = t * e * n * nets * 9 * hidden
    params = nets * 4 * (4 * hidden * hidden + hidden * (env_spec.obs_dim + env_spec.state_dim + env_spec.num_actions))
    envs = (e + tc.eval_envs) * n * 256
    return int(4 * (rollout + update + params + envs)) + PROCESS_BYTES


def _check_memory(spec: RunSpec) -> None:
    """The one-line error, before anything is allocated, for a run this machine cannot hold."""
    from fleetbench.common.hardware import available_memory

    env_spec = scenarios.make(spec.scenario, num_envs=1, seed=0, **spec.env_overrides).spec
    need, have = memory_need(spec, env_spec), available_memory()
    if need > 0.8 * have:
        cfg = spec.algo_cfg
        sizes = ", ".join(f"{k} = {getattr(cfg, k):,}" for k in ("num_envs", "rollout_steps", "hidden") if hasattr(cfg, k))
        raise ConfigError(f"num_envs / rollout_steps / hidden / train.eval_envs: this run needs about {need / 2**30:,.1f} "
                          f"GiB ({sizes}, train.eval_envs = {spec.trainer_cfg.eval_envs:,}), more than 80% of the "
                          f"{have / 2**30:.1f} GiB this machine has available; make them smaller")


def _open_run(spec: RunSpec, rd: RunDir) -> str:
    """The run directory's config hash; a directory holding something else is the one-line error."""
    h = spec.config_hash()
    old = rd.read_config()
    if old is not None:
        if not spec.same_run(old):
            diff = "; ".join(spec.differences(old)) or "the same fields"
            raise ConfigError(f"run: {rd} holds a run with another config (hash {old.get('config_hash')} != {h}: "
                              f"{diff}){other_env(old)}; use another --out")
        h = old.get("config_hash", h)
    elif rd.path.exists() and not rd.partial_start():
        raise ConfigError(f"run: {rd} exists and is not a fleetbench run directory; use another --out")
    return h


def _start(spec: RunSpec, rd: RunDir, h: str, env, algo, device: str, steps_per_update: int) -> dict:
    """A fresh run: config.json, an empty log, the first observation."""
    revision = algorithm_entry(spec.algo)[0].revision
    rd.start(dict(spec.to_json(), config_hash=h, versions=dict(versions(spec.scenario), algorithm_revision=revision),
                  device=device, cpu=cpu_description(), steps_per_update=steps_per_update,
                  traits=spec.algo_cfg.traits().to_json()))
    result = env.reset()
    algo.begin(result)
    return {"counters": {"update": 0, "env_steps": 0, "cum_depletions": 0, "cum_episodes": 0, "above": 0,
                         "wall": 0.0, "stopped_early": False},
            "result": result, "ep_return": np.zeros(env.num_envs), "last_eval": None}


def _resume(spec: RunSpec, rd: RunDir, env, algo, echo) -> dict:
    """Everything back from the newest valid checkpoint (a corrupt one is skipped with a
    warning); log rows written after it are cut."""
    def restore(ck: dict, path) -> None:  # a payload that does not restore falls back like a corrupt file
        problem = training_payload_problem(ck, env.num_envs)
        if problem:
            raise ConfigError(f"checkpoint: {path} {problem}")
        try:
            algo.load_state_dict(ck["algo"])
            env.set_state(ck["env"])
        except ConfigError as exc:
            raise ConfigError(f"checkpoint: {path}: {exc}") from None
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError, OverflowError) as exc:
            raise ConfigError(f"checkpoint: {path} holds state this run cannot take ({type(exc).__name__}: "
                              f"{_first_line(exc)})") from None

    ck, path = rd.load_checkpoint(spec.scenario, env.num_agents, accept=restore, echo=echo)
    rd.cut_log(ck["log_offset"], echo)
    return {"counters": ck["counters"], "result": env.current(), "ep_return": ck["ep_return"],
            "last_eval": ck["last_eval"], "checkpoint": path}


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
    keep_freed_memory()  # the update's tensors reuse freed memory instead of page-faulting it in again
    _check_memory(spec)
    if spec.trainer_cfg.tensorboard and importlib.util.find_spec("tensorboard") is None:  # asked for: never silence
        raise ConfigError("train.tensorboard: true, but tensorboard is not installed (pip install tensorboard, or "
                          "the [tensorboard] extra); metrics.jsonl is always written")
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
    if not tc.early_stop_patience:  # the floor: at least eval_min_steps env steps between evaluations
        eval_every = max(eval_every, -(-tc.eval_min_steps // steps_per_update))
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
    counters = st["counters"]
    if progress:  # what precision=auto resolved to, said once (and in the summary, also when quiet)
        echo(f"{run}: {getattr(cfg, 'precision', 'fp32')} precision, {torch.get_num_threads()} torch thread(s), "
             f"{cpu_description().get('model_name', 'unknown CPU')}")
    tb = _tensorboard(run, echo) if tc.tensorboard else None
    log = rd.open_log()
    t_start = time.perf_counter() - counters["wall"]

    def checkpoint() -> None:
        log.flush()
        os.fsync(log.fileno())
        if tc.csv:  # derived from the log, so a resume's cut never leaves a row the log lacks
            rd.write_csv()
        rd.write_checkpoint(counters["update"], {
            "format": CHECKPOINT_FORMAT, "scenario": spec.scenario, "num_agents": n, "algo_name": spec.algo,
            "config_hash": h, "algo": algo.state_dict(), "env": env.get_state(), "counters": dict(counters),
            "ep_return": st["ep_return"].copy(), "last_eval": st["last_eval"],
            "log_offset": rd.log_size()})

    if not resumed and tc.imitation_iters:  # the warm start, then a checkpoint so that a kill keeps it
        counters["imitation_env_steps"] = dagger(spec, algo, eval_env, eval_seeds, lambda row: _log(log, row, tb), echo)
        counters["wall"] = time.perf_counter() - t_start
        checkpoint()
    bar = Progress(f"{spec.algo} {spec.scenario} seed {spec.seed}", num_updates * steps_per_update,
                   initial=counters["env_steps"], unit="step", enabled=progress)  # after it: its rate is RL's
    stop_at = counters["update"] + stop_after if stop_after else None
    while counters["update"] < num_updates and not counters["stopped_early"]:
        # collect -> update
        try:
            episodes, t_inf, t_sim = _collect(algo, env, st)
            extra = algo.after_rollout([ep["cost"] for ep in episodes])
            t3 = time.perf_counter()
            stats = algo.update(st["result"])
            t_upd = time.perf_counter() - t3
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError, OverflowError) as exc:
            if "checkpoint" not in st:
                raise
            # the first update from a checkpoint whose (checksummed) state restored but does not
            # train, such as optimizer moments of the wrong kind: nothing of it was written
            log.close()
            raise ConfigError(f"checkpoint: {st['checkpoint']} restores but training cannot continue from it "
                              f"({type(exc).__name__}: {_first_line(exc)})") from None
        if st.pop("checkpoint", None) is not None:
            rd.clear_done()  # only now: a checkpoint that cannot continue leaves the folder as it was
        counters["cum_episodes"] += len(episodes)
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
    return {"run": str(run), "resumed": resumed, **counters, "last_eval": st["last_eval"],
            "precision": getattr(cfg, "precision", "fp32"), "torch_threads": torch.get_num_threads()}


def _postfix(last_eval: dict | None, headline: tuple[str, ...]) -> dict:
    """The progress display's eval part: the first two headline metrics of the last evaluation."""
    return {k: float(last_eval[k]) for k in headline[:2]} if last_eval else {}


def _tensorboard(run: Path, echo):
    from torch.utils.tensorboard import SummaryWriter  # installed: train() checked before anything started

    return SummaryWriter(str(files.make_dirs(run / "tensorboard")))  # it opens its files by path: no link on the way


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
