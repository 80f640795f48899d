"""Optuna TPE studies, in-process, seeded, with resumable journal storage: the paper's A.2 (SEA-MAPPO's
safety parameters) with the A.3 sensitivity plots, and ``fleetbench tune``, the same protocol for
any arm over its config's ``tuning_space`` (issue 26: every arm tuned alike).

Objective (paper A.2): f = 0.4 * goal completion + 0.4 * mean battery - 0.2 * depletion rate,
from the run's last greedy evaluation (``fleetbench tune``: the mean of the last three, less
noisy; the same for every arm). A.2's search space (Table A1): alpha_s [0.05, 1.0], readiness
[0.01, 0.5], lambda_d [0.5, 5.0], b_mask [0.15, 0.50] (the paper's lower bound 0.10 is below
b_crit = 0.15, which the simulator rejects, so we start at b_crit).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path

from fleetbench.common import ConfigError, files
from fleetbench.common.rundir import CONFIG, RunDir

from .config import PROTOCOL_CADENCE
from .objectives import DESCRIPTIONS, last3

SPACE = {"w_safety": (0.05, 1.0), "w_ready": (0.01, 0.5), "w_deplete": (0.5, 5.0), "env.b_mask": (0.15, 0.50)}
OBJECTIVE = "0.4*goal_completion + 0.4*mean_battery - 0.2*depletion_rate (last greedy eval)"


def objective_signature(scenario: str, steps: int, overrides: dict, space: dict | None = None,
                        objective: str = OBJECTIVE, algo: str | None = None) -> str:
    body = {"objective": objective, "space": SPACE if space is None else space, "scenario": scenario, "steps": steps,
            "overrides": overrides}
    if algo is not None:  # A.2's signature predates the field: its journals keep matching
        body["algo"] = algo
    payload = json.dumps(body, sort_keys=True, default=list)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


TUNE_OBJECTIVE = "0.4*goal_completion + 0.4*mean_battery - 0.2*depletion_rate (mean of the last 3 greedy evals)"


#: Seconds after which a journal lock nobody refreshes is taken to be a killed process's.
STALE_LOCK_S = 30


def a2_score(ev: dict) -> float:
    """The paper's A.2 objective of one greedy evaluation row."""
    return 0.4 * ev["goal_completion"] + 0.4 * ev["mean_battery"] - 0.2 * ev["depletion_rate"]


def run_safety_study(study_dir: Path, scenario: str, n_trials: int, steps: int, overrides: dict, seed: int = 0,
                     out_dir: Path | None = None, echo=print) -> dict:
    """The paper's A.2: SEA-MAPPO over SPACE, the objective from the last greedy evaluation."""
    return run_study(study_dir, "sea-mappo", scenario, {k: (lo, hi, "linear") for k, (lo, hi) in SPACE.items()},
                     n_trials, steps, overrides, seed=seed, out_dir=out_dir, echo=echo, name="sea-mappo-safety",
                     journal="sea_safety.journal", objective=lambda ev, rows: a2_score(ev), signature=objective_signature(scenario, steps, overrides),
                     title="A.2 study", figure="figA3_sensitivity")


def _last3(rows: list[dict], objective: str = "a2") -> float:
    """``fleetbench tune``'s objective (bench/objectives.py) over a run's last three greedy evaluations."""
    return last3(rows, objective)


def tune(study_dir: Path, algo: str, scenario: str, n_trials: int, steps: int, overrides: dict, seed: int = 1000,
         space: dict | None = None, echo=print, confirm_seeds: int = 2, confirm_top: int = 2,
         objective: str = "constrained") -> dict:
    """``fleetbench tune``: TPE over the arm's ``tuning_space`` (or ``space``), the same objective and
    budget for every arm. ``seed`` is the trials' training seed and the sampler's: keep it apart
    from the evaluation seeds (the matrices use 0-4), so that tuning never sees the test runs.
    Then the confirmation (``confirm``): a single seed's best is often a lucky seed. Before
    anything trains, the objective is audited on the scenario (``audit.objective_audit``): one
    under which a scripted strategy scores above the intended one is refused."""
    with files.root(study_dir):  # every trial, confirmation and figure stays inside it
        from fleetbench.algorithms import algorithm_entry

        from .audit import objective_audit
        from .identity import resolve

        algo_cls, cfg_cls = algorithm_entry(algo)
        space = dict(cfg_cls.tuning_space if space is None else space)
        if not space:
            raise ConfigError(f"space: {algo} has no tuning_space of its own (its config class declares none); "
                              "give --space KEY=LOW:HIGH[:log]")
        for k, (lo, hi, scale) in space.items():
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi) or scale not in ("linear", "log") or (
                    scale == "log" and lo <= 0):
                raise ConfigError(f"space.{k}: needs finite low < high and scale linear or log (log: low > 0), got "
                                  f"{(lo, hi, scale)}")
            for v in (lo, hi):  # a key the arm lacks, or an integer field: refused before the study folder exists
                try:
                    resolve(algo, scenario, seed, {**overrides, k: str(float(v))})
                except ConfigError as exc:
                    raise ConfigError(f"space.{k}: TPE proposes real numbers in [{lo}, {hi}] and this setting "
                                      f"refuses {float(v)} ({exc})") from None
        gamed = objective_audit(scenario, objective, episodes=8, seed=0, overrides=overrides)
        if not gamed.ok:
            s = gamed.beaten_by[0]
            raise ConfigError(f"objective: under {objective!r} on {scenario} the strategy {s} ({gamed.scores[s]:.3f}) beats "
                              f"the intended one ({gamed.scores[gamed.intended[0]]:.3f}); choose another --objective "
                              "(`fleetbench audit --objective NAME` shows the table)")
        described = DESCRIPTIONS[objective] if objective != "a2" else TUNE_OBJECTIVE
        for later in ("figures", "tuning.json", "confirm"):  # refused now, not after the trials
            files.check(Path(study_dir) / later)

        res = run_study(study_dir, algo, scenario, space, n_trials, steps, overrides, seed=seed,
                        out_dir=Path(study_dir) / "figures", echo=echo, name=f"{algo}-tune", journal="tune.journal",
                        objective=lambda ev, rows: _last3(rows, objective),
                        signature=objective_signature(scenario, steps, overrides, space, described, algo),
                        title=f"tune {algo}", figure="tuning_sensitivity")
        from fleetbench.common import atomic_write_text

        summary = {"algo": algo, "scenario": scenario, "seed": seed, "steps_per_trial": steps, "trials": res["trials"],
                   "objective": described, "objective_name": objective, "space": {k: list(v) for k, v in space.items()}, "overrides": overrides,
                   "best_value": res["best_value"], "best_params": res["best_params"], "all": res["all"],
                   "versions": {"algorithm_revision": algo_cls.revision}}  # its trials' and confirmations' code
        if confirm_seeds:
            summary["confirmation"] = confirm(Path(study_dir), algo, scenario, steps, overrides, seed, space, res["all"],
                                              confirm_seeds, confirm_top, echo, objective)
            res["winner"] = summary["confirmation"]["winner"]
            res["winner_params"] = summary["confirmation"]["winner_params"]
        atomic_write_text(Path(study_dir) / "tuning.json", json.dumps(summary, indent=2) + "\n")
        return {**res, "written": str(Path(study_dir) / "tuning.json")}


def trial_precisions(study_dir: Path) -> set[str]:
    """The precisions a study's runs (trials and confirmation runs) were trained in, as each
    resolved ``auto`` on its machine: the study's recorded overrides cannot say."""
    out = set()
    for cfg in Path(study_dir).rglob(CONFIG):
        meta = RunDir(cfg.parent).read_config() or {}
        if (meta.get("algo_config") or {}).get("precision"):
            out.add(meta["algo_config"]["precision"])
    return out


def default_params(algo: str, scenario: str, seed: int, overrides: dict, keys) -> dict:
    """What a run without tuning uses for ``keys`` (the paper's setting, or what ``overrides`` set)."""
    import dataclasses

    from fleetbench import scenarios
    from .identity import resolve

    spec = resolve(algo, scenario, seed, overrides)
    scen = scenarios.scenario_config(scenario, **spec.env_overrides)
    return {k: getattr(scen, k[4:]) if k.startswith("env.") else getattr(spec.algo_cfg, k) for k in keys
            if k.startswith("env.") or k in {f.name for f in dataclasses.fields(spec.algo_cfg)}}


def confirm(study_dir: Path, algo: str, scenario: str, steps: int, overrides: dict, seed: int, space: dict,
            trials: list[dict], n_seeds: int, top: int, echo=print, objective: str = "a2") -> dict:
    """The protocol's second step: the ``top`` best trials and the untuned setting ("default": the
    paper's) retrained on seeds ``seed + 1 .. seed + n_seeds``, the same budget; the best mean of
    the objective wins, so a lucky tuning seed does not pick the setting. Runs live in
    ``confirm/<candidate>/seed<S>``; a finished one (DONE) is read, not retrained, so a committed
    study (no checkpoints) confirms again without training."""
    from .identity import resolve
    from .trainer import train

    ranked = sorted(trials, key=lambda t: -t["value"])[:top]
    cands = [("default", default_params(algo, scenario, seed, overrides, space))]
    cands += [(f"trial_{t['slot']:03d}", t["params"]) for t in ranked]
    out = []
    for name, params in cands:
        scores = {}
        for s in range(seed + 1, seed + 1 + n_seeds):
            run = study_dir / "confirm" / name / f"seed{s}"
            rd = RunDir(run)
            spec = resolve(algo, scenario, s, {**PROTOCOL_CADENCE, **overrides, **{k: str(v) for k, v in params.items()}})
            done = rd.done()
            fits = done is not None and spec.same_run(rd.read_config()) and (
                done.get("env_steps", 0) >= steps or bool(done.get("stopped_early")))
            if done is not None and not fits:
                raise ConfigError(f"confirm: {run} holds a finished run of other settings or a smaller budget; "
                                  "remove it or use another --runs directory")
            if done is None:
                echo(f"confirm: {name} on seed {s}")
                train(spec, steps, run, progress=False, echo=lambda line: None)
            scores[str(s)] = _last3(rd.read_log(), objective)
        mean = sum(scores.values()) / len(scores)
        out.append({"candidate": name, "params": params, "scores": scores, "mean": mean})
        echo(f"confirm: {name}: mean {mean:.4f} over seeds {', '.join(scores)}")
    win = max(out, key=lambda c: c["mean"])
    return {"seeds": list(range(seed + 1, seed + 1 + n_seeds)), "top": top, "candidates": out,
            "winner": win["candidate"], "winner_params": win["params"],
            "rule": "the best mean objective over the confirmation seeds"}


def run_study(study_dir: Path, algo: str, scenario: str, space: dict, n_trials: int, steps: int, overrides: dict,
              seed: int, out_dir: Path | None, echo, name: str, journal: str, objective, signature: str,
              title: str, figure: str) -> dict:
    study_dir = Path(study_dir)
    with files.root(study_dir):
        return _locked_study(study_dir, algo, scenario, space, n_trials, steps, overrides, seed, out_dir, echo, name,
                             journal, objective, signature, title, figure)


def _locked_study(study_dir: Path, algo, scenario, space, n_trials, steps, overrides, seed, out_dir, echo, name,
                  journal, objective, signature, title, figure) -> dict:
    import fcntl

    files.make_dirs(study_dir)
    # One study process per folder at a time: a second one waits for the first (and then finds its
    # trials done). Without it, the second took the first's live trial for a killed one and failed
    # it. The kernel drops the lock with its process, so a killed study never blocks the next.
    guard = os.fdopen(files.open_file(study_dir / ".study.lock", os.O_WRONLY | os.O_APPEND | os.O_CREAT), "a")
    fcntl.flock(guard, fcntl.LOCK_EX)
    try:
        return _run_study(study_dir, algo, scenario, space, n_trials, steps, overrides, seed, out_dir, echo, name,
                          journal, objective, signature, title, figure)
    finally:
        guard.close()


def _run_study(study_dir: Path, algo: str, scenario: str, space: dict, n_trials: int, steps: int, overrides: dict,
               seed: int, out_dir: Path | None, echo, name: str, journal_name: str, objective_fn, sig: str,
               title: str, figure: str) -> dict:
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    from .identity import resolve

    from .trainer import train

    # The journal's lock is a plain file (O_EXCL), released by Optuna after STALE_LOCK_S without a
    # refresh, whatever the path. Optuna's default lock is a symlink to the journal: under a
    # relative runs folder (the default runs/<profile>) its target dangles, so a lock left by a
    # killed process was never seen as stale and the next study spun at 100% CPU for ever. Such a
    # dangling link (from an earlier fleetbench) cannot be a live lock of ours: it is removed.
    from optuna.storages.journal import JournalFileOpenLock

    # Optuna opens both by path itself: a link planted at either is refused (files.check), never
    # resolved (it used to be: the journal was written wherever a planted link pointed).
    journal = os.path.abspath(study_dir / journal_name)
    lock = Path(journal + ".lock")
    if lock.is_symlink() and not lock.exists():
        files.unlink(lock)
    files.check(journal)
    files.check(lock)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:  # the journal is read here, whole: one that Optuna cannot replay is someone else's file
        storage = JournalStorage(JournalFileBackend(journal, lock_obj=JournalFileOpenLock(journal, STALE_LOCK_S)))
        study = optuna.create_study(study_name=name, storage=storage, direction="maximize",
                                    sampler=optuna.samplers.TPESampler(seed=seed), load_if_exists=True)
        have = study.user_attrs.get("objective_signature")
        study.get_trials(deepcopy=False)
    except (ValueError, KeyError, TypeError, AssertionError, AttributeError, IndexError, RecursionError) as exc:
        raise ConfigError(f"study: {journal} is damaged or not an Optuna journal ({type(exc).__name__}); "
                          "move it away to start the study again") from None
    if have is None:
        study.set_user_attr("objective_signature", sig)
        study.set_user_attr("objective", OBJECTIVE)
    elif have != sig:
        raise ConfigError(f"study: {study_dir / journal_name} was made for another objective, space or budget "
                          f"(signature {have} != {sig}); use another --runs directory")

    def objective(trial, slot: int):
        params = {k: trial.suggest_float(k, lo, hi, log=scale == "log") for k, (lo, hi, scale) in space.items()}
        ov = {**PROTOCOL_CADENCE, **overrides, **{k: str(v) for k, v in params.items()}}
        spec = resolve(algo, scenario, seed, ov)  # scored by its last evaluations: at the study's cadence
        run = study_dir / f"trial_{slot:03d}"
        summary = train(spec, steps, run, progress=False, echo=lambda s: None)
        return objective_fn(summary["last_eval"], RunDir(run).read_log())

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
    from fleetbench.common.progress import Progress

    bar = Progress(title, n_trials, initial=done, unit="trial", enabled=done < n_trials)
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
    figures = (sensitivity_plots(complete, Path(out_dir), list(space), title, figure,
                                 log={k for k, v in space.items() if v[2] == "log"}) if out_dir is not None else [])
    every = [{"slot": t.user_attrs.get("slot"), "value": t.value, "params": t.params} for t in complete]
    return {"trials": len(complete), "best_value": best.value, "best_params": best.params, "figures": figures,
            "all": every}


def sensitivity_plots(trials, out_dir: Path, names: list[str] | None = None, title: str = "A.2 study",
                      figure: str = "figA3_sensitivity", log: set[str] = frozenset()) -> list[str]:
    """A.3: objective against each parameter over the completed trials (PNG and PDF)."""
    from fleetbench.analysis.figures import pyplot, save_figure

    names = list(SPACE) if names is None else names
    plt = pyplot()
    files.make_dirs(out_dir)
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3.4), sharey=True, squeeze=False)
    axes = axes[0]
    vals = [t.value for t in trials]
    for ax, name in zip(axes, names):
        ax.scatter([t.params[name] for t in trials], vals, s=22, c=range(len(trials)), cmap="viridis")
        ax.set_xlabel(name)
        if name in log:
            ax.set_xscale("log")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("objective")
    fig.suptitle(f"{'A.3 sensitivity' if figure == 'figA3_sensitivity' else title}: {len(trials)} TPE trials "
                 f"(colour = trial order); objective {OBJECTIVE if figure == 'figA3_sensitivity' else TUNE_OBJECTIVE}",
                 fontsize=9)
    paths = save_figure(fig, out_dir, figure)
    plt.close(fig)
    return paths
