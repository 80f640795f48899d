"""Reading run directories (and nothing else): tolerant of unfinished runs and a torn last line."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from common import ConfigError

__all__ = ["Run", "read_runs", "read_metrics"]


@dataclass
class Run:
    path: Path
    algo: str
    scenario: str
    seed: int
    tag: str
    config: dict
    updates: list[dict] = field(default_factory=list)
    evals: list[dict] = field(default_factory=list)
    done: bool = False

    @property
    def num_agents(self) -> int:
        return int(self.config["scenario_config"]["num_agents"])

    @property
    def env_steps(self) -> int:
        return self.updates[-1]["env_steps"] if self.updates else 0

    def series(self, key: str, kind: str = "eval") -> tuple[list[int], list[float]]:
        rows = self.evals if kind == "eval" else self.updates
        pts = [(r["env_steps"], r[key]) for r in rows if r.get(key) is not None]
        return [p[0] for p in pts], [float(p[1]) for p in pts]


def read_metrics(path: Path) -> list[dict]:
    """metrics.jsonl rows; a last line cut off by a killed writer is ignored, any other bad line raises."""
    rows = []
    lines = path.read_text().split("\n") if path.exists() else []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if i >= len(lines) - 2:  # the torn tail of an interrupted run
                break
            raise ConfigError(f"runs: {path} line {i + 1} is not valid JSON") from None
    return rows


def read_runs(root: str | Path) -> list[Run]:
    """Every run directory under ``root`` (found by its config.json)."""
    root = Path(root)
    if not root.is_dir():
        raise ConfigError(f"runs: {root} is not a directory")
    runs = []
    for cfg_path in sorted(root.rglob("config.json")):
        d = cfg_path.parent
        try:
            cfg = json.loads(cfg_path.read_text())
            algo, scenario, seed = cfg["algo"], cfg["scenario"], int(cfg["seed"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue  # not a fleetbench run
        rows = read_metrics(d / "metrics.jsonl")
        m = re.fullmatch(r"seed\d+-(.+)", d.name)  # matrix variants live in seed<S>-<tag> directories
        tag = m.group(1) if m else ""
        if "studies" in d.relative_to(root).parts:  # Optuna trials are not part of the comparison
            tag = "study"
        runs.append(Run(d, algo, scenario, seed, tag, cfg, [r for r in rows if r.get("kind") == "update"],
                        [r for r in rows if r.get("kind") == "eval"], (d / "DONE").exists()))
    if not runs:
        raise ConfigError(f"runs: no fleetbench run directories under {root} (each run has a config.json)")
    return runs
