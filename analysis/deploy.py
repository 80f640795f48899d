"""The Figure 8 and Table 9 analogues from ``fleetbench testbed compare`` data (a JSON file).

Figure 8 in the paper is the physical deployment; here each shipped policy is shown in fleetbench's
simulator, through its exported script on the rps shim, and on the official classic simulator.
Table 9's analogue counts the N = 7 robot-trials on the official simulator (the paper: 10 trials
x 7 robots, 100% goal completion, 0 depletion events).
"""

from __future__ import annotations

import json
from pathlib import Path

from fleetbench.common import files

from .tables import Table, write_table

COLUMNS = (("simulator", "fleetbench simulator"), ("shim", "exported script, rps shim"),
           ("official", "exported script, official rps"))


def read_compare(path: str | Path) -> dict:
    return json.loads(Path(path).read_text())


def deploy_table(data: dict) -> Table:
    cols = [c for c, _ in COLUMNS if any(c in r for r in data["rows"])]
    rows = []
    for r in data["rows"]:
        for c in cols:
            m = r.get(c)
            if m is None:
                continue
            official_rule = m["testbed"]["errors"]["collision"] if "testbed" in m else "-"
            rows.append([f"N = {r['num_agents']}", dict(COLUMNS)[c], f"{m['goal_completion']:.3f}", m["depletion_events"],
                         m["collisions"], official_rule, m["boundary_violations"], f"{m['mean_final_battery']:.3f}",
                         m["robot_trials"]])
    return Table("fig8_deploy", f"Deployment side by side ({data['episodes']} episodes per run, seed {data['seed']}); "
                 "collisions and boundary violations as the exported script counts them (centres < 0.11 m, the validator's rule)",
                 ["fleet", "where", "goal completion", "depletion events", "collisions",
                  "official-rule collision iterations (centres < 0.11 m)", "boundary violations",
                  "mean final battery", "robot-trials"], rows, data)


def table9(data: dict) -> Table | None:
    row = next((r for r in data["rows"] if r["num_agents"] == 7 and "official" in r), None)
    if row is None:
        return None
    m = row["official"]
    tb = m["testbed"]
    rows = [["Deployment trials", row["episodes"]], ["Robots per trial", 7], ["Total robot-trials", m["robot_trials"]],
            ["Goal completion", f"{100 * m['goal_completion']:.1f}%"], ["Depletion events", m["depletion_events"]],
            ["Collisions (script's count)", m["collisions"]],
            ["Official simulator: collision / boundary / actuator errors",
             f"{tb['errors']['collision']} / {tb['errors']['boundary']} / {tb['errors']['actuator']}"],
            ["Official simulator: estimated real time", f"{tb['estimate_s']} s"],
            ["Minimum final battery", f"{m['min_final_battery']:.3f}"],
            ["Predictor R^2 with measured power", "not measurable without hardware (fleetbench energy sim2real: shipped telemetry)"]]
    return Table("table9_deploy", f"Table 9 analogue: {row['run']} on the official classic Robotarium simulator",
                 ["Metric", "Value"], rows, {})


def make_deploy_outputs(data: dict, out_dir: Path) -> list[str]:
    from .figures import pyplot, save_figure

    files.make_dirs(out_dir)
    write_table(deploy_table(data), out_dir)
    written = [str(out_dir / "fig8_deploy.md"), str(out_dir / "fig8_deploy.csv")]
    t9 = table9(data)
    if t9 is not None:
        write_table(t9, out_dir)
        written += [str(out_dir / "table9_deploy.md"), str(out_dir / "table9_deploy.csv")]
    plt = pyplot()
    cols = [c for c, _ in COLUMNS if any(c in r for r in data["rows"])]
    rows = sorted(data["rows"], key=lambda r: r["num_agents"])
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    width = 0.8 / len(cols)
    panels = (("goal_completion", "goal completion", (0, 1.05)), ("mean_final_battery", "mean final battery", (0, 1)),
              ("unsafe", "depletion events + collisions", None))
    for ax, (key, label, ylim) in zip(axes, panels):
        for k, c in enumerate(cols):
            xs, ys = [], []
            for i, r in enumerate(rows):
                if c in r:
                    m = r[c]
                    xs.append(i + (k - (len(cols) - 1) / 2) * width)
                    ys.append(m["depletion_events"] + m["collisions"] if key == "unsafe" else m[key])
            bars = ax.bar(xs, ys, width, label=dict(COLUMNS)[c])
            if key == "unsafe":  # usually all zero: print the counts
                ax.bar_label(bars, fmt="%d", fontsize=7)
        ax.set_xticks(range(len(rows)), [f"N = {r['num_agents']}" for r in rows])
        ax.set_ylabel(label)
        if ylim:
            ax.set_ylim(*ylim)
        else:
            top = max([r[c]["depletion_events"] + r[c]["collisions"] for r in rows for c in cols if c in r] + [0])
            ax.set_ylim(0, max(1, top) * 1.2)
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"Deployment analogue (Figure 8): shipped policies, {data['episodes']} episodes each")
    fig.tight_layout()
    written += save_figure(fig, out_dir, "fig8_deploy")
    return written
