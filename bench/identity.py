"""Run identity: what a run is (its spec and config hash), which code and environment made it, and
how a command line's ``--set`` overrides become a spec. Every command that names a run (train,
eval, export, render, the matrix, the studies) asks this module whether a folder holds it."""

from __future__ import annotations

import dataclasses
import json
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fleetbench import scenarios
from fleetbench.algorithms import algorithm_config, algorithm_entry
from fleetbench.algorithms.base import scenario_mask
from fleetbench.common import ConfigError, apply_overrides
from fleetbench.common.rundir import NON_SEMANTIC, RunDir, config_digest

from .config import TrainerConfig

__all__ = ["RunSpec", "resolve", "load_run", "env_version", "algorithm_revision", "other_env", "versions",
           "MAX_SEED", "settings_of_run"]


def _plain(value: Any) -> Any:
    """A value as config.json stores it (tuples as lists, other types as text): what runs compare."""
    return json.loads(json.dumps(value, default=str))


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
    NON_SEMANTIC = NON_SEMANTIC

    def config_hash(self) -> str:
        return config_digest(self.to_json())

    def same_run(self, meta: dict) -> bool:
        """Does a run directory's config.json (``meta``) hold this run? The same hash, or the same
        values field by field where a field the run predates has its default value now. So adding a
        config field (with a default that keeps the old behaviour) leaves committed runs valid,
        while changing a value, or a default a run used, does not."""
        if env_version(meta) != scenarios.scenario_env_version(self.scenario):  # other episodes: never the same run
            return False
        if algorithm_revision(meta) != algorithm_entry(self.algo)[0].revision:  # another arm's code
            return False
        if meta.get("config_hash") == self.config_hash():
            return True
        cur = self.to_json()
        if any(meta.get(k) != cur[k] for k in ("algo", "scenario", "seed")):
            return False
        # a field a run predates is compared with what runs before it used (the config's ``legacy``),
        # else with its default: a new option whose default changes behaviour leaves old runs theirs
        defaults = {"algo_config": {**dataclasses.asdict(algorithm_config(self.algo)),
                                    **getattr(type(self.algo_cfg), "legacy", {})},
                    "scenario_config": dataclasses.asdict(scenarios.scenario_config(self.scenario)),
                    "trainer_config": dataclasses.asdict(TrainerConfig())}
        for section, dflt in defaults.items():
            old, new = dict(meta.get(section) or {}), cur[section]
            for k in set(old) | set(new):
                if section == "trainer_config" and k in self.NON_SEMANTIC:
                    continue
                if k not in new:
                    return False  # a field that no longer exists: not the same code's run
                if _plain(old[k] if k in old else dflt.get(k)) != _plain(new[k]):
                    return False
        return True


    def differences(self, meta: dict, limit: int = 4) -> list[str]:
        """The fields in which a run directory's config.json (``meta``) differs from this run, as
        ``section.field: old -> new`` (at most ``limit``; for the one-line mismatch error)."""
        cur = self.to_json()
        out = [f"{k}: {meta.get(k)!r} -> {cur[k]!r}" for k in ("algo", "scenario", "seed") if meta.get(k) != cur[k]]
        for section in ("algo_config", "env_overrides", "trainer_config"):
            old, new = meta.get(section) or {}, cur[section]
            for k in sorted(set(old) | set(new)):
                if section == "trainer_config" and k in self.NON_SEMANTIC:
                    continue
                if _plain(old.get(k)) != _plain(new.get(k)):
                    out.append(f"{section}.{k}: {old.get(k, '(absent)')!r} -> {new.get(k, '(absent)')!r}")
        return out[:limit] + ([f"and {len(out) - limit} more"] if len(out) > limit else [])


def settings_of_run(meta: dict) -> tuple[str, str, int, dict]:
    """(algo, scenario, seed, settings) that rebuild a run from its config.json (``train --from``):
    every algorithm field that still exists, the scenario's overrides as ``env.X`` and the
    trainer's fields as ``train.X``, typed as stored; fields the code no longer has are left out."""
    algo, scenario = meta["algo"], meta["scenario"]
    fields = {f.name for f in dataclasses.fields(algorithm_entry(algo)[1]) if f.init}
    out = {k: v for k, v in (meta.get("algo_config") or {}).items() if k in fields}
    out.update({f"env.{k}": v for k, v in (meta.get("env_overrides") or {}).items()})
    t_fields = {f.name for f in dataclasses.fields(TrainerConfig) if f.init}
    out.update({f"train.{k}": v for k, v in (meta.get("trainer_config") or {}).items() if k in t_fields})
    return algo, scenario, int(meta["seed"]), out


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
        from fleetbench.common.hardware import resolve_precision

        algo_cfg = dataclasses.replace(algo_cfg, precision=resolve_precision("auto", device))
    scen_fields = {f.name for f in dataclasses.fields(scenarios.scenario_config(scenario))}
    if "mask" in scen_fields:  # one setting, the scenario's mask, under the algorithm contract's rule
        e_over["mask"] = scenario_mask(algo, algo_cfg, e_over.get("mask"))
    elif algo_cfg.traits().uses_mask:
        raise ConfigError(f"scenario: {algo} applies the scenario's action mask and {scenario} has no mask setting")
    scen_cfg = scenarios.scenario_config(scenario, **e_over)  # validates, e.g. b_mask >= b_crit
    e_over = {k: getattr(scen_cfg, k) for k in e_over}  # typed values
    trainer_cfg = apply_overrides(TrainerConfig(), t_over, "train")
    if seed + trainer_cfg.eval_seed >= 2 ** 64:  # the test environments' seed must be a valid seed too
        raise ConfigError(f"train.eval_seed: seed + eval_seed must be < 2**64, got {seed} + {trainer_cfg.eval_seed}")
    return RunSpec(algo, scenario, seed, algo_cfg, e_over, trainer_cfg)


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
    try:
        cur_env = scenarios.scenario_env_version(str(meta.get("scenario")))
    except ConfigError:
        cur_env = v
    if v != cur_env:
        return f" (trained on environment v{v}; this fleetbench is v{cur_env}, docs/scenarios.md)"
    try:
        cur = algorithm_entry(str(meta.get("algo")))[0].revision
    except ConfigError:
        return ""
    r = algorithm_revision(meta)
    return "" if r == cur else (f" (trained by revision {r} of {meta.get('algo')}; this fleetbench's is {cur}, "
                                "docs/algorithms.md, \"Revisions\")")


def versions(scenario: str) -> dict:
    """The code a run of ``scenario`` is made with: packages, the QP solver, the environment version."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for pkg in ("fleetbench", "numpy", "torch", "clarabel", "numba", "gymnasium", "pettingzoo"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    from fleetbench.scenarios.cbf import FAST_PATH_SOLVER

    out["barrier_qp"] = FAST_PATH_SOLVER  # absent in runs made before the dual active-set kernel
    out["environment"] = scenarios.scenario_env_version(scenario)  # absent in runs on environment v1 (docs/scenarios.md, "Episode rules")
    return out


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
