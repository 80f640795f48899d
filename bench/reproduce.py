"""``fleetbench reproduce --profile smoke|quick|standard|paper``: run matrix, studies, tables, figures, REPORT.md.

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
- ``paper``: the paper's budgets (10 M steps, 5 seeds, all sizes, 4 x 3 grid at 5 M, 60-trial
  study), meant for a cluster (``--backend ray`` with ``RAY_ADDRESS``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from common import ConfigError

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
    runs_dir: str = ""  # default: runs/<name>
    out_dir: str = ""  # default: <runs>/figures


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
    "paper": Profile("paper", "navigation-n7", (0, 1, 2, 3, 4), 10_000_000, {"train.early_stop_patience": "500"},
                     ("navigation-n4", "navigation-n14"), (0.1, 0.2, 0.4, 0.6), (0.1, 0.2, 0.3), 5_000_000, 60, 5_000_000),
}


def profile(name: str) -> Profile:
    if name not in PROFILES:
        raise ConfigError(f"profile: unknown name {name!r}; valid choices: {', '.join(PROFILES)}")
    return PROFILES[name]


def jobs_for(p: Profile) -> list:
    """Every run of a profile, seed-major (every arm's seed 0 first), so that a matrix stopped part
    of the way holds the same seeds for every arm."""
    arms = p.arms or tuple((a, "", {}) for a in ALGOS)
    jobs = []
    for seed in p.seeds:
        for algo, tag, over in arms:
            jobs += expand([algo], [p.main_scenario], [seed], p.steps, p.overrides, {tag: over})
    algo, tag, over = p.scaling_arm
    for seed in p.seeds[:p.scaling_seeds]:
        jobs += expand([algo], list(p.scaling_scenarios), [seed], p.steps, p.overrides, {tag: over})
    if p.sweep:
        algo, limits, seeds = p.sweep
        jobs += expand([algo], [p.main_scenario], seeds, p.steps, p.overrides,
                       {f"limit{lim:g}": {"cost_limit": lim} for lim in limits})
    if p.contrast:
        algos, seeds = p.contrast
        jobs += expand(list(algos), [p.main_scenario], seeds, p.steps, p.overrides,
                       {"timedrain": {"env.battery_drain": "total"}})
    if p.grid_beta:
        variants = {f"beta{b}-gammab{g}": {"w_energy": b, "w_balance": g} for b in p.grid_beta for g in p.grid_gamma_b}
        jobs += expand(["ea-mappo"], [p.main_scenario], p.seeds[:1], p.grid_steps, p.overrides, variants)
    return jobs


def default_dirs(p: Profile) -> tuple[Path, Path]:
    """(runs, figures) folders of a profile: its own, so one profile never overwrites another's."""
    runs = Path(p.runs_dir or f"runs/{p.name}")
    return runs, Path(p.out_dir or runs / "figures")


def reproduce(name: str, runs: str | None, out: str | None, backend: str = "process", workers: int | None = None,
              echo=print) -> dict:
    from analysis import regenerate

    from .studies import run_safety_study

    p = profile(name)
    d_runs, d_out = default_dirs(p)
    runs_dir, out = Path(runs or d_runs), Path(out or d_out)
    records = run_matrix(jobs_for(p), runs_dir, backend=backend, workers=workers, echo=echo)
    study = None
    if p.study_trials:
        study = run_safety_study(runs_dir / "studies", p.main_scenario, p.study_trials, p.study_steps, p.overrides,
                                 seed=0, out_dir=Path(out), echo=echo)
    result = regenerate(runs_dir, out, profile=name, extra=(study or {}).get("figures", []))
    # "skipped" stays regenerate's count of unreadable runs; runs the matrix found finished are "already_done"
    result.update(ran=sum(r["status"] == "ran" for r in records),
                  already_done=sum(r["status"] != "ran" for r in records), study=study)
    return result


def dumps(d: dict) -> str:
    return json.dumps(d, indent=2, default=str)
