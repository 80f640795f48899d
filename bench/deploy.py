"""``fleetbench testbed compare``: shipped (or trained) policies in fleetbench's simulator, through
the exported script on the rps shim, and on the official classic simulator, side by side.

The data behind the Figure 8 / Table 9 analogues (``analysis/deploy.py`` draws them). The paper's
Figure 8 and Table 9 are physical runs on GTernal robots; the official classic simulator is the
closest public stand-in, so the claim checked here is the transfer of the exported script.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from fleetbench.common import ConfigError, atomic_write_text
from fleetbench.common.rundir import RunDir


def _shipped() -> tuple[str, ...]:
    """Every shipped policy (bench/pretrained/<scenario>/policy.pt), smallest fleet first."""
    dirs = [p.parent for p in Path(__file__).with_name("pretrained").glob("*/policy.pt")]
    size = lambda d: RunDir(d).read_config()["scenario_config"]["num_agents"]  # noqa: E731
    return tuple(f"pretrained:{d.name}" for d in sorted(dirs, key=lambda d: (size(d), d.name)))


DEFAULT_RUNS = _shipped()


def _summary(res: dict, robots: int) -> dict:
    finals = np.asarray(res["final_batteries"], dtype=float)  # [episodes, N]
    return {"goal_completion": res["goal_completion"], "depletion_events": res["depletion_events"],
            "collisions": res["collisions"], "boundary_violations": res["boundary_violations"],
            "mean_final_battery": float(finals.mean()), "min_final_battery": float(finals.min()),
            "robot_trials": int(finals.size), "steps": res["steps"], "testbed": res["testbed"]}


def deploy_compare(runs=DEFAULT_RUNS, episodes: int = 10, seed: int = 0, official: bool | None = None,
                   echo=print) -> dict:
    """One row per run: our simulator (``fleetbench eval``, the same number of episodes), the
    exported script on the shim, and the same script and seeds on the official simulator."""
    if episodes < 1:
        raise ConfigError(f"episodes: must be >= 1, got {episodes}")
    from .export import export_policy, official_rps_available, testbed_run  # torch: not at import (--help)
    from .policy_io import eval_run

    if official is None:
        official = official_rps_available()
    elif official and not official_rps_available():
        raise ConfigError("official: the official Robotarium simulator is not installed (the [testbed] extra)")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for run in runs:
            t0 = time.perf_counter()
            ev = eval_run(run, episodes=episodes, seed=seed, write=False)
            exp = Path(tmp) / str(run).replace(":", "_").replace("/", "_")
            info = export_policy(run, exp)
            shim = testbed_run(exp, seed=seed, episodes=episodes)
            n = shim["robots"]
            row = {"run": str(run), "scenario": info["scenario"], "algo": info["algo"], "env_steps": info["env_steps"],
                   "mask": info["mask"], "num_agents": n, "episodes": episodes, "seed": seed,
                   "simulator": {"goal_completion": ev["goal_completion"], "depletion_events": round(ev["depletion_rate"] * n * episodes),
                                 "collisions": round(ev["collisions"] * episodes), "boundary_violations": round(ev["boundary_violations"] * episodes),
                                 "mean_final_battery": ev["mean_battery"], "robot_trials": n * episodes},
                   "shim": _summary(shim, n)}
            if official:
                row["official"] = _summary(testbed_run(exp, seed=seed, episodes=episodes, official=True), n)
            row["wall_s"] = round(time.perf_counter() - t0, 1)
            echo(f"{run}: simulator {row['simulator']['goal_completion']:.3f} / shim {row['shim']['goal_completion']:.3f}"
                 + (f" / official {row['official']['goal_completion']:.3f}" if official else "")
                 + f" goal completion ({row['wall_s']} s)")
            rows.append(row)
    return {"episodes": episodes, "seed": seed, "official": official, "rows": rows}


def write_compare(result: dict, out: str | Path) -> Path:
    return atomic_write_text(out, json.dumps(result, indent=2) + "\n")
