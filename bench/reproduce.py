"""``fleetbench reproduce --profile smoke|quick|standard|answer|paper``: run matrix, studies, tables, figures, REPORT.md.

Every profile writes the same kinds of outputs, each into its own folders by default (runs under
``runs/PROFILE``, tables and figures under ``runs/PROFILE/figures``), except ``standard``, whose
runs are the committed answer in ``results/standard`` and whose tables and figures are
``paper_figures/``. Running another profile never touches either.

- ``smoke``: a few minutes on the 2-core machine. Tiny networks and budgets, every code path
  (all five algorithms, three fleet sizes, the A.1 grid, the A.2 Optuna study).
- ``quick``: about an hour on the 2-core machine. The paper's network and PPO settings, 2 seeds,
  50k env steps per run on navigation-n7, SEA-MAPPO at N = 4 and 14 for scaling, a 2 x 2 A.1 grid and a
  4-trial A.2 study at 20k steps.
- ``standard``: the benchmark's answer (issue 16), several sittings on the 2-core machine,
  resumable. Seven arms on navigation-n7 x 5 seeds at 204,800 env steps (MAPPO, EA-MAPPO,
  SEA-MAPPO with the paper's mask and with the invariant mask, masking alone, MAPPO-Lag,
  MAPPO-PID-Lag), SEA-MAPPO (invariant) at N = 4 and 14 x 5 seeds, a MAPPO-Lag cost-limit sweep
  (3 limits x 3 seeds) and SEA-MAPPO / MAPPO-Lag under the time-driven battery (3 seeds).
- ``answer``: the benchmark's answer v2 (issue 26): nine arms, each tuned (``results/tuning``), on
  a slack and a binding constraint, with scaling arms, cost-limit sweeps and the time-driven
  contrast on both; about 15 hours on the 2-core machine with 2 workers (docs/reproduction.md).
- ``paper``: the paper's budgets (10 M steps, 5 seeds, all sizes, 4 x 3 grid at 5 M, 60-trial
  study), meant for a cluster (``--backend ray`` with ``RAY_ADDRESS``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from fleetbench.common import ConfigError, files

from .config import PROTOCOL_CADENCE
from .matrix import expand, run_matrix

ALGOS = ["mappo", "ea-mappo", "sea-mappo", "mappo-lag", "mappo-pidlag"]

TINY_NET = {"num_envs": "4", "rollout_steps": "20", "chunk_length": "10", "hidden": "32", "ppo_epochs": "2",
            "num_minibatches": "2", "train.eval_envs": "8", "train.eval_every": "0.34"}


@dataclass(frozen=True)
class Profile:
    name: str
    main_scenario: str
    seeds: tuple[int, ...]
    steps: int
    overrides: dict = field(default_factory=dict)
    scaling_scenarios: tuple[str, ...] = ()
    grid_beta: tuple[float, ...] = ()
    grid_gamma_b: tuple[float, ...] = ()
    grid_steps: int = 0
    study_trials: int = 0
    study_steps: int = 0
    #: (algo, tag, overrides) per arm of the main comparison; empty: every algorithm in ALGOS, untagged
    arms: tuple = ()
    scaling_arm: tuple = ("sea-mappo", "", {})
    scaling_seeds: int = 1  # the first k seeds
    #: a Lagrangian cost-limit sweep: (algo, limits, seeds); the default limit's runs come from the main arms
    sweep: tuple = ()
    #: arms rerun under the time-driven battery: (algos, seeds)
    contrast: tuple = ()
    #: the families (main scenarios) the contrast runs on; empty: every family
    contrast_families: tuple = ()
    runs_dir: str = ""  # default: runs/<name>
    out_dir: str = ""  # default: <runs>/figures
    #: more scenario families, each (main scenario, scaling scenarios): every arm, seed, scaling arm
    #: and contrast runs on each as on (main_scenario, scaling_scenarios); each gets its own tables
    #: and REPORT.md under <out>/<main scenario>/
    more_families: tuple = ()
    #: further arms at the scaling sizes, beside scaling_arm
    more_scaling_arms: tuple = ()
    #: further cost-limit sweeps: (algo, scenario, limits, seeds)
    more_sweeps: tuple = ()
    #: a folder of `fleetbench tune` studies (<algo>/tuning.json): every arm whose algorithm has a
    #: tuning_space runs with its study's confirmed winner; a missing or unconfirmed study is an error
    tuned_from: str = ""
    #: roles the main results fill: (role, candidate arm names "algo" or "algo/tag" of the main arms).
    #: A scaling arm whose algo is "@role", or a contrast name "@role", stands for the role's pick
    #: (``picks``): its runs wait until every main run of every candidate has finished
    picks: tuple = ()
    #: settings per algorithm for every run of it, beside its tuned ones: e.g. the multiplier rule a
    #: committed matrix was trained with, now that the arm's default is another
    algo_settings: dict = field(default_factory=dict)

    def __post_init__(self):
        # a profile's runs evaluate exactly every train.eval_every (its rules read evaluations at that cadence)
        object.__setattr__(self, "overrides", {**PROTOCOL_CADENCE, **self.overrides})

    def families(self) -> tuple:
        return ((self.main_scenario, tuple(self.scaling_scenarios)),) + tuple(self.more_families)

    def main_arms(self) -> tuple:
        return self.arms or tuple((a, "", {}) for a in ALGOS)

    def scaling_arms(self) -> tuple:
        return ((self.scaling_arm,) if self.scaling_arm else ()) + tuple(self.more_scaling_arms)

    def contrast_mains(self) -> tuple:
        mains = tuple(m for m, _ in self.families())
        bad = [m for m in self.contrast_families if m not in mains]
        if bad:
            raise ConfigError(f"contrast_families: {bad[0]!r} is not a family of profile {self.name} ({', '.join(mains)})")
        return tuple(m for m in mains if not self.contrast_families or m in self.contrast_families)


PROFILES = {
    "smoke": Profile("smoke", "navigation-n4", (0, 1), 240, TINY_NET, ("navigation-n7", "navigation-n14"),
                     (0.1, 0.4), (0.2,), 160, 2, 160),
    "quick": Profile("quick", "navigation-n7", (0, 1), 51_200, {"train.eval_every": "0.0625"},
                     ("navigation-n4", "navigation-n14"), (0.2, 0.4), (0.1, 0.2), 19_200, 4, 19_200),
    "standard": Profile(
        "standard", "navigation-n7", (0, 1, 2, 3, 4), 204_800, {"train.eval_every": "0.02"},
        ("navigation-n4", "navigation-n14"),
        arms=(("mappo", "", {}), ("ea-mappo", "", {}), ("sea-mappo", "", {}),
              ("sea-mappo", "invariant", {"env.mask": "invariant"}),
              ("ea-mappo", "mask-only", {"use_mask": "true", "env.mask": "paper"}),
              ("mappo-lag", "", {}), ("mappo-pidlag", "", {})),
        scaling_arm=("sea-mappo", "invariant", {"env.mask": "invariant"}), scaling_seeds=5,
        sweep=("mappo-lag", (0.005, 0.08), (0, 1, 2)),
        contrast=(("sea-mappo", "mappo-lag"), (0, 1, 2)),
        runs_dir="results/standard", out_dir="paper_figures"),
    # The benchmark's answer v2 (issue 26, environment v2): nine arms on a slack and a binding
    # constraint, each arm with its confirmed tuning (results/tuning), the cheaper shared network
    # of the sizing pilot, 160 updates per run (the plateau pilot, docs/performance.md). The sweep's
    # limits bracket what the limit pilot reached (0.365 per robot-episode at limit 0.05 after
    # 256,000 steps; docs/algorithms.md): the default 0.02 and 0.2 below it, 0.3 and 0.4 around it.
    # The scaling and contrast arms are the best masking and the best Lagrangian arm, picked from the
    # main runs by the tuning objective once they have all finished (``picks``, docs/reproduction.md).
    # Precision is pinned to fp32, the precision every run and tuning trial of it was trained in
    # (machines without bf16 matrix units, where `auto` gives fp32): on a CPU with AVX512-BF16 `auto`
    # would give bf16, and one matrix would hold runs of two precisions.
    # The time-driven contrast runs on the slack family only: under that battery the binding
    # family's starts leave no strategy that keeps the constraint (every robot idles its battery
    # away while a teammate held at its reserve keeps the episode going; docs/scenarios.md).
    "answer": Profile(
        "answer", "navigation-n7", (0, 1, 2, 3, 4), 256_000,
        {"hidden": "128", "ppo_epochs": "5", "train.eval_every": "0.05", "precision": "fp32"},
        ("navigation-n4", "navigation-n14"),
        arms=(("mappo", "", {}), ("ea-mappo", "", {}), ("sea-mappo", "", {}),
              ("sea-mappo", "invariant", {"env.mask": "invariant"}),
              ("ea-mappo", "mask-only", {"use_mask": "true", "env.mask": "paper"}),
              ("mappo-lag", "", {}), ("mappo-pidlag", "", {}), ("mappo-replace", "", {}),
              ("mappo-replace-penalty", "", {})),
        picks=(("masking", ("sea-mappo", "sea-mappo/invariant", "ea-mappo/mask-only")),
               ("lagrangian", ("mappo-lag", "mappo-pidlag"))),
        scaling_arm=("@masking", "", {}), scaling_seeds=5, more_scaling_arms=(("@lagrangian", "", {}),),
        contrast=(("@masking", "@lagrangian"), (0, 1, 2)), contrast_families=("navigation-n7",),
        more_families=(("navigation-scarce-n7", ("navigation-scarce-n4", "navigation-scarce-n14")),),
        more_sweeps=(("mappo-lag", "navigation-scarce-n7", (0.2, 0.3, 0.4), (0, 1, 2)),
                     ("mappo-pidlag", "navigation-scarce-n7", (0.2, 0.3, 0.4), (0, 1, 2))),
        tuned_from="results/tuning", runs_dir="results/answer", out_dir="paper_figures/answer",
        # its Lagrangian runs were trained with OmniSafe's multiplier and the reward's discount on the
        # centred cost advantage, before those became options with other defaults (docs/algorithms.md)
        algo_settings={"mappo-lag": {"lambda_rule": "adam", "cost_gamma": "0.99", "cost_scale": "none"},
                       "mappo-pidlag": {"cost_gamma": "0.99", "cost_scale": "none"}}),
    "paper": Profile("paper", "navigation-n7", (0, 1, 2, 3, 4), 10_000_000, {"train.early_stop_patience": "500"},
                     ("navigation-n4", "navigation-n14"), (0.1, 0.2, 0.4, 0.6), (0.1, 0.2, 0.3), 5_000_000, 60, 5_000_000),
}


def profile(name: str) -> Profile:
    if name not in PROFILES:
        raise ConfigError(f"profile: unknown name {name!r}; valid choices: {', '.join(PROFILES)}")
    return PROFILES[name]


def tuned_settings(p: Profile) -> dict[str, dict]:
    """algo -> its settings in this profile: ``p.algo_settings``, then the confirmed winner of its
    `fleetbench tune` study under ``p.tuned_from``, for every algorithm of the profile's arms that
    has a tuning_space. The study must have been run with the profile's shared settings (its
    non-trainer ``--set`` values, apart from the arm's own parameters), or its winner answers
    another question."""
    fixed_settings = {a: dict(s) for a, s in p.algo_settings.items()}
    if not p.tuned_from:
        return fixed_settings
    from fleetbench.algorithms import algorithm_entry

    from fleetbench.common.hardware import resolve_precision

    from .studies import trial_precisions
    from .identity import algorithm_revision

    out = {}
    for algo in dict.fromkeys(a for a, _, _ in p.main_arms() + p.scaling_arms() if not a.startswith("@")):
        algo_cls, cfg_cls = algorithm_entry(algo)
        if not cfg_cls.tuning_space:
            continue
        path = Path(p.tuned_from) / algo / "tuning.json"
        try:
            study = json.loads(path.read_text())
            winner = study["confirmation"]["winner_params"]
        except (OSError, ValueError, KeyError, TypeError):
            raise ConfigError(f"tuned_from: {path} holds no confirmed tuning of {algo} (run `fleetbench tune --algo "
                              f"{algo}` into {path.parent}; docs/algorithms.md, \"Tuning every arm alike\")") from None
        if algorithm_revision(study) != algo_cls.revision:
            raise ConfigError(f"tuned_from: {path} tuned revision {algorithm_revision(study)} of {algo}, this fleetbench "
                              f"runs revision {algo_cls.revision} (docs/algorithms.md, \"Revisions\"); tune it again")
        def fixed(over: dict) -> dict:  # the shared settings: not trainer fields, not the tuned ones, not
            # the precision (`auto` names no precision; it is compared as each side resolved it, below)
            return {k: str(v) for k, v in over.items()
                    if not k.startswith("train.") and k not in winner and k != "precision"}

        shared, theirs = fixed(p.overrides), fixed(study.get("overrides") or {})
        if shared != theirs:
            raise ConfigError(f"tuned_from: {path} was tuned with settings {theirs}, the profile runs {shared}")
        mine, tuned_in = resolve_precision(str(p.overrides.get("precision", "auto"))), trial_precisions(path.parent)
        if tuned_in and tuned_in != {mine}:
            raise ConfigError(f"tuned_from: {path} was tuned in precision {', '.join(sorted(tuned_in))}, the profile "
                              f"runs {mine} on this machine (pin it with the profile's \"precision\" override)")
        out[algo] = {k: str(v) for k, v in winner.items()}
    return {a: {**fixed_settings.get(a, {}), **out.get(a, {})} for a in {**fixed_settings, **out}}


def arm_name(algo: str, tag: str) -> str:
    return f"{algo}/{tag}" if tag else algo


#: What a role's pick maximises: the tuning objective (``fleetbench tune``'s, the same for every arm).
PICK_RULE = ("the candidate with the highest mean, over every seed of every family's main scenario, of the "
             "tuning objective (0.4 goal completion + 0.4 mean battery - 0.2 depletion rate, mean of a run's "
             "last 3 greedy evaluations); the first listed wins a tie")


def picks(p: Profile, runs_dir, record: bool = False) -> dict:
    """role -> the arm name it stands for, or None while a main run of a candidate is unfinished.

    A pick is the best candidate by ``PICK_RULE`` on the profile's own main runs (the role asks for
    "the best masking arm"; a pick is a choice of what to run, not a claim: the report compares the
    candidates with intervals). Once made it is kept in ``<runs>/picks.json`` (written with
    ``record``), so more seeds or runs later never move the arms already trained at other sizes."""
    from fleetbench.common import atomic_write_text
    from fleetbench.common.rundir import RunDir

    from .matrix import job_status
    from .studies import _last3

    if not p.picks:
        return {}
    path = Path(runs_dir) / "picks.json"
    try:
        kept = json.loads(path.read_text())
    except OSError:
        kept = {}
    except ValueError:
        raise ConfigError(f"picks: {path} is not JSON; remove it and the picks are made again from the runs") from None
    tuned = tuned_settings(p)
    arms = {arm_name(a, tag): (a, tag, {**tuned.get(a, {}), **over}) for a, tag, over in p.main_arms()}
    out, changed = {}, False
    for role, cands in p.picks:
        bad = [c for c in cands if c not in arms]
        if bad:
            raise ConfigError(f"picks.{role}: {bad[0]!r} is not a main arm of profile {p.name} ({', '.join(arms)})")
        if role in kept:
            if kept[role].get("arm") not in cands:
                raise ConfigError(f"picks: {path} picks {kept[role].get('arm')!r} for {role}, not one of {list(cands)}")
            out[role] = kept[role]["arm"]
            continue
        scores, ready = {}, True
        for c in cands:
            algo, tag, over = arms[c]
            jobs = [j for main, _ in p.families() for j in expand([algo], [main], p.seeds, p.steps, p.overrides, {tag: over})]
            if any(job_status(j, runs_dir) != "done" for j in jobs):
                ready = False
                break
            scores[c] = sum(_last3(RunDir(j.run_dir(runs_dir)).read_log()) for j in jobs) / len(jobs)
        if not ready:
            out[role] = None
            continue
        best = max(cands, key=lambda c: (scores[c], -cands.index(c)))
        kept[role] = {"arm": best, "scores": scores, "rule": PICK_RULE}
        out[role], changed = best, True
    if changed and record:
        atomic_write_text(path, json.dumps(kept, indent=2, sort_keys=True) + "\n")
    return out


def jobs_for(p: Profile, runs_dir=None, record: bool = False) -> list:
    """Every run of a profile, seed-major (every arm's seed 0 first), so that a matrix stopped part
    of the way holds the same seeds for every arm: the main runs first (the picks read them), then
    the scaling, sweep, contrast and grid runs by seed, so that one stopped after the main runs
    answers every question at the seeds it has. A scaling or contrast arm that stands for a role
    (``Profile.picks``) is in the list once ``picks`` has made its pick under ``runs_dir``
    (``waiting`` counts the runs that are not yet)."""
    tuned = tuned_settings(p)
    arms = tuple((a, tag, {**tuned.get(a, {}), **over}) for a, tag, over in p.main_arms())
    by_name = {arm_name(a, tag): (a, tag, over) for a, tag, over in arms}
    picked = picks(p, runs_dir, record) if runs_dir is not None else {role: None for role, _ in p.picks}

    def fill(name: str):  # an arm name, or a role -> its pick's name; None while it waits
        return picked.get(name[1:]) if name.startswith("@") else name

    scaling = []
    for a, tag, over in p.scaling_arms():
        if a.startswith("@"):
            if fill(a) is not None:
                scaling.append(by_name[fill(a)])
        else:
            scaling.append((a, tag, {**tuned.get(a, {}), **over}))
    main_jobs, jobs = [], []
    families = p.families()
    for seed in p.seeds:
        for main, _ in families:
            for algo, tag, over in arms:
                main_jobs += expand([algo], [main], [seed], p.steps, p.overrides, {tag: over})
    for seed in p.seeds[:p.scaling_seeds]:
        for _, sizes in families:
            for algo, tag, over in scaling:
                jobs += expand([algo], list(sizes), [seed], p.steps, p.overrides, {tag: over})
    sweeps = ((p.sweep[0], p.main_scenario, *p.sweep[1:]),) if p.sweep else ()
    for algo, scen, limits, seeds in sweeps + tuple(p.more_sweeps):
        jobs += expand([algo], [scen], seeds, p.steps, {**p.overrides, **tuned.get(algo, {})},
                       {f"limit{lim:g}": {"cost_limit": lim} for lim in limits})
    if p.contrast:  # arms named "algo" (the untagged arm), "algo/tag" or "@role"
        names, seeds = p.contrast
        names = {fill(n) for n in names} - {None}
        for main in p.contrast_mains():
            for algo, tag, over in arms:
                if arm_name(algo, tag) in names:
                    jobs += expand([algo], [main], seeds, p.steps, p.overrides,
                                   {f"timedrain-{tag}" if tag else "timedrain": {**over, "env.battery_drain": "total"}})
    if p.grid_beta:
        variants = {f"beta{b}-gammab{g}": {"w_energy": b, "w_balance": g} for b in p.grid_beta for g in p.grid_gamma_b}
        jobs += expand(["ea-mappo"], [p.main_scenario], p.seeds[:1], p.grid_steps, p.overrides, variants)
    rank = {seed: k for k, seed in enumerate(p.seeds)}  # a seed outside the profile's list goes last
    return main_jobs + sorted(jobs, key=lambda j: rank.get(j.seed, len(rank)))


def waiting(p: Profile, picked: dict) -> int:
    """How many runs of the profile stand for a role not picked yet (not in ``jobs_for``'s list)."""
    unpicked = {f"@{role}" for role, arm in picked.items() if arm is None}
    sizes = sum(len(s) for _, s in p.families())
    n = sum(len(p.seeds[:p.scaling_seeds]) * sizes for a, _, _ in p.scaling_arms() if a in unpicked)
    if p.contrast:
        n += sum(len(p.contrast[1]) * len(p.contrast_mains()) for name in set(p.contrast[0]) if name in unpicked)
    return n


def default_dirs(p: Profile) -> tuple[Path, Path]:
    """(runs, figures) folders of a profile: its own, so one profile never overwrites another's."""
    runs = Path(p.runs_dir or f"runs/{p.name}")
    return runs, Path(p.out_dir or runs / "figures")


def reproduce(name: str, runs: str | None, out: str | None, backend: str = "process", workers: int | None = None,
              echo=print) -> dict:
    p = profile(name)
    d_runs, d_out = default_dirs(p)
    runs_dir, out = Path(runs or d_runs), Path(out or d_out)
    with files.root(runs_dir, out):  # the defaults too: no write below either follows a link
        return _reproduce(p, runs_dir, out, backend, workers, echo)


def _reproduce(p: Profile, runs_dir: Path, out: Path, backend: str, workers: int | None, echo) -> dict:
    from .studies import run_safety_study

    jobs = jobs_for(p, runs_dir, record=True)
    records = run_matrix(jobs, runs_dir, backend=backend, workers=workers, echo=echo)
    ran = sum(r["status"] == "ran" for r in records)
    while True:  # the main runs just finished may fill a role: its runs follow in the same sitting
        more = jobs_for(p, runs_dir, record=True)
        if len(more) == len(jobs):
            break
        echo(f"picks: {picks(p, runs_dir)}; {len(more) - len(jobs)} more runs")
        jobs, records = more, run_matrix(more, runs_dir, backend=backend, workers=workers, echo=echo)
        ran += sum(r["status"] == "ran" for r in records)
    study = None
    if p.study_trials:
        study = run_safety_study(runs_dir / "studies", p.main_scenario, p.study_trials, p.study_steps, p.overrides,
                                 seed=0, out_dir=Path(out), echo=echo)
    result = figures_for(p, runs_dir, out, extra=(study or {}).get("figures", []))
    # "skipped" stays regenerate's count of unreadable runs; runs the matrix found finished are "already_done"
    picked = picks(p, runs_dir)
    result.update(ran=ran, already_done=len(records) - ran, study=study, picks=picked, waiting=waiting(p, picked))
    return result


def plan(p: Profile, runs: str | None) -> dict:
    """What ``reproduce`` would do, without training: every job's status (done / partial / new)
    under the runs folder, counted, the unfinished ones per scenario and the next few to train."""
    from collections import Counter

    from .matrix import job_status

    runs_dir = Path(runs or default_dirs(p)[0])
    jobs = jobs_for(p, runs_dir)
    status = [job_status(j, runs_dir) for j in jobs]
    left = [j for j, st in zip(jobs, status) if st != "done"]
    picked = picks(p, runs_dir)
    wait = waiting(p, picked)
    return {"profile": p.name, "runs": str(runs_dir), "jobs": len(jobs) + wait,
            **{k: status.count(k) for k in ("done", "partial", "new")}, "waiting": wait,
            **({"picks": picked} if picked else {}),
            "env_steps_total": sum(j.steps for j in jobs) + wait * p.steps,
            "left_by_scenario": dict(Counter(j.scenario for j in left)),
            "next": [str(j.run_dir(runs_dir)) for j in left[:5]]}


def figures_for(p: Profile | None, runs_dir, out, **kw) -> dict:
    """``regenerate`` for a profile's runs: one REPORT.md, or with several scenario families one per
    family, under ``<out>/<main scenario>/`` (each from that family's scenarios only), and
    ``<out>/REPORT.md``, the headline across the families (``headline``: its path)."""
    from fleetbench.analysis import DEPLOY_DATA, regenerate
    from fleetbench.analysis.report import write_headline
    from fleetbench.analysis.runs import read_runs

    if p is None or not p.more_families:
        return regenerate(runs_dir, out, profile=p.name if p else None, **kw)
    # unreadable runs are warned about (and listed) by each family's report, not here
    runs = read_runs(runs_dir, warn=lambda line: None, finished_only=kw.get("finished_only", False))
    families = {main: [r for r in runs if r.scenario in {main, *sizes}] for main, sizes in p.families()}
    families = {m: rs for m, rs in families.items() if any(r.scenario == m for r in rs)}  # a matrix part of the way
    # the shipped policies' deployment is one study, no family's evidence: once, beside the headline
    deploy = kw.pop("deploy", DEPLOY_DATA)
    res = {main: regenerate(runs_dir, Path(out) / main, profile=p.name, scenarios={main, *sizes}, deploy=None, **kw)
           for main, sizes in p.families() if main in families}
    if deploy is not None and Path(deploy).is_file():
        from fleetbench.analysis.deploy import make_deploy_outputs, read_compare

        files.make_dirs(out)
        res["deploy"] = [str(f) for f in make_deploy_outputs(read_compare(deploy), Path(out))]
    try:  # the roles picked so far (``picks``), as recorded
        kept = json.loads((Path(runs_dir) / "picks.json").read_text())
    except (OSError, ValueError):
        kept = {}
    res["headline"] = str(write_headline(families, Path(out), p.name, picks=kept,
                                         deploy=[Path(f).name for f in res.get("deploy", [])]))
    return res


def dumps(d: dict) -> str:
    return json.dumps(d, indent=2, default=str)
