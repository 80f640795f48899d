"""The comparison table of docs/plugins.md: BenchMARL runs (``result.json`` of
``fleetbench_benchmarl.run``) beside fleetbench runs (run directories of ``fleetbench train``),
each by its greedy evaluation at the end of training on the same 64 test layouts per seed.

    python -m fleetbench_benchmarl.compare runs/benchmarl-compare     # prints a Markdown table
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from fleetbench.common.rundir import RunDir

METRICS = ("goal_completion", "goal_reached_ever", "depletion_rate", "mean_battery")


def collect(root: Path) -> dict[str, list[dict]]:
    """arm -> one row per seed: env steps, wall seconds and the greedy metrics at the end."""
    arms: dict[str, list[dict]] = defaultdict(list)
    for res in sorted(root.rglob("result.json")):
        r = json.loads(res.read_text())
        arms[r["algorithm"] + ("" if r.get("lr") == 5e-05 else f" (lr {r['lr']:g})")].append(
            {"seed": r["seed"], "steps": r["frames"], "wall_s": r["wall_s"], **{k: r["greedy"][k] for k in METRICS}})
    for cfg in sorted(root.rglob("config.json")):
        rd = RunDir(cfg.parent)
        meta, done = rd.read_config(), rd.done()
        if done is None or "algo" not in meta:
            continue
        last = [row for row in rd.read_log() if row.get("kind") == "eval"][-1]
        upd = [row for row in rd.read_log() if row.get("kind") == "update"][-1]
        arms[f"fleetbench {meta['algo']}"].append({"seed": meta["seed"], "steps": last["env_steps"],
                                                   "wall_s": upd["wall_s"], **{k: last[k] for k in METRICS}})
    return dict(arms)


def table(arms: dict[str, list[dict]]) -> str:
    head = "| arm | seeds | env steps | wall s (mean) | " + " | ".join(METRICS) + " |"
    lines = [head, "|" + "---|" * (4 + len(METRICS))]
    for arm, rows in arms.items():
        rows = sorted(rows, key=lambda r: r["seed"])
        cells = []
        for k in METRICS:
            xs = [r[k] for r in rows]
            cells.append(f"{np.mean(xs):.3f} (" + ", ".join(f"{x:.3f}" for x in xs) + ")")
        lines.append(f"| {arm} | {', '.join(str(r['seed']) for r in rows)} | {rows[0]['steps']:,} | "
                     f"{np.mean([r['wall_s'] for r in rows]):.0f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(table(collect(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/benchmarl-compare"))))
