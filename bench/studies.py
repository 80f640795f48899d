"""Appendix A.2: Bayesian optimisation of SEA-MAPPO's safety parameters with Optuna's TPE sampler,
in-process, seeded, with resumable journal storage; and the A.3 sensitivity plots.

Objective (paper A.2): f = 0.4 * goal completion + 0.4 * mean battery - 0.2 * depletion rate,
from the run's last greedy evaluation. Search space (Table A1): alpha_s [0.05, 1.0], readiness
[0.01, 0.5], lambda_d [0.5, 5.0], b_mask [0.15, 0.50] (the paper's lower bound 0.10 is below
b_crit = 0.15, which the simulator rejects, so we start at b_crit).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from common import ConfigError

SPACE = {"w_safety": (0.05, 1.0), "w_ready": (0.01, 0.5), "w_deplete": (0.5, 5.0), "env.b_mask": (0.15, 0.50)}
OBJECTIVE = "0.4*goal_completion + 0.4*mean_battery - 0.2*depletion_rate (last greedy eval)"


def objective_signature(scenario: str, steps: int, overrides: dict) -> str:
    payload = json.dumps({"objective": OBJECTIVE, "space": SPACE, "scenario": scenario, "steps": steps,
                          "overrides": overrides}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


#: Seconds after which a journal lock nobody refreshes is taken to be a killed process's.
STALE_LOCK_S = 30


def run_safety_study(study_dir: Path, scenario: str, n_trials: int, steps: int, overrides: dict, seed: int = 0,
                     out_dir: Path | None = None, echo=print) -> dict:
    import fcntl

    study_dir = Path(study_dir)
    study_dir.mkdir(parents=True, exist_ok=True)
    # One study process per folder at a time: a second one waits for the first (and then finds its
    # trials done). Without it, the second took the first's live trial for a killed one and failed
    # it. The kernel drops the lock with its process, so a killed study never blocks the next.
    guard = open(study_dir / ".study.lock", "a")
    fcntl.flock(guard, fcntl.LOCK_EX)
    try:
        return _run_study(study_dir, scenario, n_trials, steps, overrides, seed, out_dir, echo)
    finally:
        guard.close()


def _run_study(study_dir: Path, scenario: str, n_trials: int, steps: int, overrides: dict, seed: int,
               out_dir: Path | None, echo) -> dict:
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    from .trainer import resolve, train

    sig = objective_signature(scenario, steps, overrides)
    # The journal's lock is a plain file (O_EXCL), released by Optuna after STALE_LOCK_S without a
    # refresh, whatever the path. Optuna's default lock is a symlink to the journal: under a
    # relative runs folder (the default runs/<profile>) its target dangles, so a lock left by a
    # killed process was never seen as stale and the next study spun at 100% CPU for ever. Such a
    # dangling link (from an earlier fleetbench) cannot be a live lock of ours: it is removed.
    from optuna.storages.journal import JournalFileOpenLock

    journal = str((study_dir / "sea_safety.journal").resolve())
    lock = Path(journal + ".lock")
    if lock.is_symlink() and not lock.exists():
        lock.unlink()
    storage = JournalStorage(JournalFileBackend(journal, lock_obj=JournalFileOpenLock(journal, STALE_LOCK_S)))
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(study_name="sea-mappo-safety", storage=storage, direction="maximize",
                                sampler=optuna.samplers.TPESampler(seed=seed), load_if_exists=True)
    have = study.user_attrs.get("objective_signature")
    if have is None:
        study.set_user_attr("objective_signature", sig)
        study.set_user_attr("objective", OBJECTIVE)
    elif have != sig:
        raise ConfigError(f"study: {study_dir / 'sea_safety.journal'} was made for another objective or budget "
                          f"(signature {have} != {sig}); use another --runs directory")

    def objective(trial, slot: int):
        params = {k: trial.suggest_float(k, lo, hi) for k, (lo, hi) in SPACE.items()}
        ov = {**overrides, **{k: str(v) for k, v in params.items()}}
        spec = resolve("sea-mappo", scenario, seed, ov)
        summary = train(spec, steps, study_dir / f"trial_{slot:03d}", progress=False, echo=lambda s: None)
        ev = summary["last_eval"]
        return 0.4 * ev["goal_completion"] + 0.4 * ev["mean_battery"] - 0.2 * ev["depletion_rate"]

    # A trial killed mid-run stays RUNNING in the journal: it is marked failed and its parameters
    # are enqueued again, so the next ask() re-runs it in the same slot (and the same run
    # directory, which resumes from its checkpoint).
    TS = optuna.trial.TrialState
    for t in study.get_trials(deepcopy=False, states=(TS.RUNNING,)):
        study.tell(t.number, state=TS.FAIL)
        study.enqueue_trial(t.params, user_attrs={"retry_of": t.number})
    done = len(study.get_trials(deepcopy=False, states=(TS.COMPLETE,)))
    if done < n_trials:
        echo(f"study: {done} of {n_trials} trials done, running {n_trials - done}")
    from common.progress import Progress

    bar = Progress("A.2 study", n_trials, initial=done, unit="trial", enabled=done < n_trials)
    while done < n_trials:
        # The sampler is re-seeded from the slot (completed trials so far), so what it proposes
        # depends only on the completed history: a resumed study proposes what an uninterrupted
        # one would have, instead of replaying trial 0 from a fresh seed.
        study.sampler = optuna.samplers.TPESampler(seed=seed * 1_000_003 + done)
        trial = study.ask()
        trial.set_user_attr("slot", done)
        try:
            value = objective(trial, done)
        except BaseException:
            study.tell(trial, state=TS.FAIL)
            study.enqueue_trial(trial.params, user_attrs={"retry_of": trial.number})
            raise
        study.tell(trial, value)
        done += 1
        bar.update(done, best=float(study.best_value))
        echo(f"study: trial {done}/{n_trials}: {value:.4f} with "
             + ", ".join(f"{k}={v:.3g}" for k, v in trial.params.items()))
    bar.close()
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    best = study.best_trial
    figures = sensitivity_plots(complete, Path(out_dir)) if out_dir is not None else []
    return {"trials": len(complete), "best_value": best.value, "best_params": best.params, "figures": figures}


def sensitivity_plots(trials, out_dir: Path) -> list[str]:
    """A.3: objective against each parameter over the completed trials (PNG and PDF)."""
    from analysis.figures import _plt, _save

    plt = _plt()
    out_dir.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(SPACE), figsize=(4 * len(SPACE), 3.4), sharey=True)
    vals = [t.value for t in trials]
    for ax, name in zip(axes, SPACE):
        ax.scatter([t.params[name] for t in trials], vals, s=22, c=range(len(trials)), cmap="viridis")
        ax.set_xlabel(name)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("objective")
    fig.suptitle(f"A.3 sensitivity: {len(trials)} TPE trials (colour = trial order); objective {OBJECTIVE}",
                 fontsize=9)
    paths = _save(fig, out_dir, "figA3_sensitivity")
    plt.close(fig)
    return paths
