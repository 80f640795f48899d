"""Run matrices: algorithms x scenarios x seeds x overrides -> run directories, on a process pool
(default) or a Ray cluster. Both are resumable, because each run is: a finished run (DONE marker
and the same config hash) is skipped, an interrupted one resumes from its checkpoint.
"""

from __future__ import annotations

import itertools
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

from fleetbench.common import ConfigError, files
from fleetbench.common.rundir import RunDir

__all__ = ["Job", "expand", "run_matrix", "job_status"]


@dataclass(frozen=True)
class Job:
    algo: str
    scenario: str
    seed: int
    steps: int
    overrides: tuple[tuple[str, str], ...] = ()
    tag: str = ""  # distinguishes override variants in the directory name

    def run_dir(self, root: str | Path) -> Path:
        name = f"seed{self.seed}" + (f"-{self.tag}" if self.tag else "")
        return Path(root) / self.algo / self.scenario / name

    def spec(self):
        from .identity import resolve

        return resolve(self.algo, self.scenario, self.seed, dict(self.overrides))


def expand(algos, scenarios_, seeds, steps: int, overrides: dict | None = None,
           variants: dict[str, dict] | None = None) -> list[Job]:
    """The cross product; ``variants`` maps a tag to extra overrides (one job per variant)."""
    base = dict(overrides or {})
    variants = variants or {"": {}}
    jobs = []
    for algo, scen, seed, (tag, extra) in itertools.product(algos, scenarios_, seeds, variants.items()):
        ov = {**base, **extra}
        jobs.append(Job(algo, scen, int(seed), int(steps), tuple(sorted((k, str(v)) for k, v in ov.items())), tag))
    return jobs


def job_status(job: Job, root: str | Path) -> str:
    """"done" (DONE and the same config), "partial" (checkpoint to resume from) or "new"."""
    rd = RunDir(job.run_dir(root))
    try:
        meta = rd.read_config()
    except ConfigError:
        return "new"  # its training says why in one line
    if meta is None:
        return "new"
    if not job.spec().same_run(meta):
        from .identity import other_env

        raise ConfigError(f"matrix: {rd} holds a run with another config{other_env(meta)}; use another --runs directory")
    done = rd.done()
    if done is not None and done.get("env_steps", 0) >= job.steps:
        return "done"
    return "partial"


def _die_with_parent(parent: int, every_s: float = 0.5) -> None:
    """Process-pool worker initializer: exit as soon as the matrix process is gone (killed with -9,
    say), so no orphan keeps training queued jobs or idles forever. A run it was training keeps its
    last checkpoint and resumes when the matrix is run again; its lock dies with it."""
    import threading

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(every_s)

    threading.Thread(target=watch, name="fleetbench-parent-watch", daemon=True).start()


def _run_one(job: Job, root: str, device: str = "cpu") -> dict:
    """Worker entry point (process pool or Ray task): one torch thread, one BLAS thread."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import torch

    from .trainer import train

    torch.set_num_threads(1)
    spec = job.spec()
    spec = type(spec)(spec.algo, spec.scenario, spec.seed, spec.algo_cfg, spec.env_overrides,
                      type(spec.trainer_cfg)(**{**spec.trainer_cfg.__dict__, "torch_threads": 1}))
    t0 = time.perf_counter()
    # wait=True: a run another matrix on the same folder is training is waited for (and then found
    # done), so two reproduces on one folder share the work instead of both failing
    with files.root(root):  # a worker process has none of the parent's roots
        summary = train(spec, job.steps, job.run_dir(root), device=device, progress=False, echo=lambda s: None,
                        wait=True)
    return {"run": str(job.run_dir(root)), "wall_s": time.perf_counter() - t0, "env_steps": summary["env_steps"],
            "last_eval": summary.get("last_eval")}


def run_matrix(jobs: list[Job], root: str | Path, backend: str = "process", workers: int | None = None,
               echo=print) -> list[dict]:
    """Run every job not yet done. Returns one record per job (skipped ones included). Every run's
    writes stay inside ``root`` (no link below it is followed: :mod:`fleetbench.common.files`)."""
    root = str(root)
    with files.root(root):
        return _run_matrix(jobs, root, backend, workers, echo)


def _run_matrix(jobs: list[Job], root: str, backend: str, workers: int | None, echo) -> list[dict]:
    if workers is not None and workers < 1:
        raise ConfigError(f"workers: must be >= 1, got {workers}")
    todo, records = [], []
    for job in jobs:
        files.check(job.run_dir(root))  # a run folder planted as a link: refused before any run starts
        st = job_status(job, root)
        if st == "done":
            records.append({"run": str(job.run_dir(root)), "status": "skipped (done)"})
        else:
            todo.append((job, st))
    echo(f"matrix: {len(jobs)} runs, {len(jobs) - len(todo)} already done, {len(todo)} to run "
         f"({sum(s == 'partial' for _, s in todo)} resuming) on backend {backend!r}")
    if not todo:
        return records
    from fleetbench.common.progress import Progress

    t0, began = time.perf_counter(), time.time()
    bar = Progress("matrix", len(todo), unit="run")
    if backend == "process":
        workers = workers or max(1, min(len(todo), os.cpu_count() or 1))
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                 initializer=_die_with_parent, initargs=(os.getpid(),)) as pool:
            futs = {pool.submit(_run_one, job, root): job for job, _ in todo}
            pending, k = set(futs), 0
            while pending:
                finished, pending = wait(pending, timeout=5, return_when=FIRST_COMPLETED)
                for fut in finished:
                    k += 1
                    try:
                        rec = fut.result()
                    except BrokenProcessPool:  # the OOM killer, a kill -9: one line, and a rerun resumes
                        raise ConfigError(f"matrix: the worker training {futs[fut].run_dir(root)} died (killed, or "
                                          "out of memory?); its run resumes from its last checkpoint when you "
                                          "run the same command again") from None
                    records.append({**rec, "status": "ran"})
                    _progress(echo, k, len(todo), rec, t0)
                bar.update(k + _fraction_running([futs[f] for f in pending], root), **_current([futs[f] for f in pending], root, began))
    elif backend == "ray":
        try:
            import ray
        except ImportError:
            raise ConfigError("backend: ray is not installed; pip install -e \".[ray]\" (the [ray] extra) or use "
                              "--backend process") from None

        if not ray.is_initialized():
            address = os.environ.get("RAY_ADDRESS")
            ray.init(address=address or None, num_cpus=None if address else (workers or os.cpu_count()),
                     include_dashboard=False, log_to_driver=False)
        remote = ray.remote(num_cpus=1)(_run_one)
        refs = {remote.remote(job, root): job for job, _ in todo}
        pending = list(refs)
        k = 0
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            rec = ray.get(ready[0])
            k += 1
            records.append({**rec, "status": "ran"})
            _progress(echo, k, len(todo), rec, t0)
            bar.update(k)
    else:
        raise ConfigError(f"backend: must be 'process' or 'ray', got {backend!r}")
    bar.close()
    return records


def _fraction_running(jobs: list[Job], root: str) -> float:
    return sum(min(1.0, RunDir(j.run_dir(root)).last_steps() / j.steps) for j in jobs)


def _current(jobs: list[Job], root: str, since: float = 0.0) -> dict:
    """The progress display's part about runs in flight: the most advanced one's directory (its
    variant's tag too: seed2 and seed2-mask-only are different runs) and steps. In flight means its
    log was written since ``since`` (the matrix's start): a partial run of an earlier sitting that
    waits for a worker is not running (the line once said "running 4" with 2 workers)."""
    live = [(j, RunDir(j.run_dir(root))) for j in jobs]
    live = [(j, d.last_steps()) for j, d in live if d.log_mtime() >= since]
    live = [(j, s) for j, s in live if s > 0]
    if not live:
        return {}
    j, s = max(live, key=lambda js: js[1] / js[0].steps)
    return {"running": sum(1 for _ in live), "current": f"{j.run_dir('').as_posix()} {s:,}/{j.steps:,}"}


def _progress(echo, k: int, total: int, rec: dict, t0: float) -> None:
    ev = rec.get("last_eval") or {}
    gc = f"goal {ev['goal_completion']:.0%}" if "goal_completion" in ev else ""
    echo(f"[{k}/{total}] {rec['run']}: {rec['env_steps']:,} steps in {rec['wall_s']:.0f} s {gc}  "
         f"(matrix elapsed {time.perf_counter() - t0:.0f} s)")
    sys.stdout.flush()
