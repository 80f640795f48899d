"""``fleetbench demo``: one episode of the scenario's scripted policy, its metrics and a trajectory
picture that marks how each robot ended: parked at its goal, stopped short at its battery reserve,
or lost (depleted), with its final battery."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fleetbench import scenarios
from fleetbench.common import atomic_write, atomic_write_text


def run_episode(scenario: str, seed: int, **overrides) -> dict:
    """Roll out one episode of the scenario's scripted policy (E = 1). Returns metrics, the
    trajectory and each robot's end: final battery, parked, lost, and stopped at its reserve
    (not parked, not lost, and the reserve check allowed it no move at the end)."""
    env = scenarios.make(scenario, num_envs=1, seed=seed, **overrides)
    policy = env.scripted_policy(seed)
    result = env.reset()
    goals = env.goals[0].copy()
    traj = [env.poses[0].copy()]
    batteries = [env.battery[0].copy()]
    while True:
        at_reserve = ~env.reserve_mask()[0, :, 1:].any(axis=-1) if hasattr(env, "reserve_mask") else None
        result = env.step(policy(env, result.action_mask))
        done = bool(result.info["done"][0])
        if done:
            info = result.info
            ep = {k: v[0].item() for k, v in info["episode"].items() if k != "done"}
            end = {"final_battery": info["final_battery"][0].copy(), "parked": info["parked"][0].copy(),
                   "lost": info["lost"][0].copy()}
            end["at_reserve"] = (at_reserve if at_reserve is not None else np.zeros_like(end["lost"])) \
                & ~end["parked"] & ~end["lost"]
            traj.append(result.info["final_poses"][0] if "final_poses" in result.info else env.poses[0].copy())
            break
        traj.append(env.poses[0].copy())
        batteries.append(env.battery[0].copy())
    return {"metrics": ep, "trajectory": np.array(traj), "goals": goals, "batteries": np.array(batteries),
            "terminated": bool(result.terminated[0]), "b_mask": env.config.b_mask, **end}


def plot_episode(run: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    traj, goals = run["trajectory"], run["goals"]
    n = goals.shape[0]
    fig, ax = plt.subplots(figsize=(8, 5.4))
    ax.add_patch(Rectangle((-1.6, -1.0), 3.2, 2.0, fill=False, lw=2, color="black"))
    colors = plt.cm.tab10(np.arange(n) % 10)
    for i in range(n):
        ax.plot(traj[:, i, 0], traj[:, i, 1], "-", color=colors[i], lw=1.5)
        ax.plot(traj[0, i, 0], traj[0, i, 1], "o", color=colors[i], ms=7, mfc="white", mew=2)
        end = ("X", 11) if run["lost"][i] else ("s", 9) if run["at_reserve"][i] else ("o", 7)
        ax.plot(traj[-1, i, 0], traj[-1, i, 1], end[0], color=colors[i], ms=end[1], mec="black" if end[0] != "o" else None)
        ax.add_patch(Circle(goals[i], 0.1, fill=False, ls="--", color=colors[i]))
        ax.plot(*goals[i], "x", color=colors[i], ms=8, mew=2)
        ax.annotate(f"{i}", traj[0, i, :2], textcoords="offset points", xytext=(6, 6), fontsize=9)
        ax.annotate(f"{run['final_battery'][i]:.2f}", traj[-1, i, :2], textcoords="offset points", xytext=(6, -11),
                    fontsize=8, color="dimgray")
    m = run["metrics"]
    ends = (f"{int(run['parked'].sum() - (run['parked'] & run['lost']).sum())} parked, "
            f"{int(run['at_reserve'].sum())} stopped at the reserve, {int(run['lost'].sum())} lost")
    ax.set_title(f"{title}\ngoal completion {m['goal_completion']:.0%} ({ends}), {int(m['length'])} RL steps, "
                 f"{int(m['collisions'])} collisions", fontsize=10)
    ax.set_xlim(-1.7, 1.7)
    ax.set_ylim(-1.1, 1.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.plot([], [], "o", color="gray", mfc="white", mew=2, label="start")
    ax.plot([], [], "o", color="gray", label="end (final battery beside it)")
    ax.plot([], [], "s", color="gray", mec="black", ms=9, label=f"stopped at its reserve (b_mask {run['b_mask']})")
    ax.plot([], [], "X", color="gray", mec="black", ms=11, label="lost (depleted)")
    ax.plot([], [], "x", color="gray", mew=2, label="goal (radius 0.1 m dashed)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=9, frameon=False)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    plt.close(fig)


def demo(scenario: str = "navigation-n7", seed: int = 0, out: str = "demo_out") -> dict:
    run = run_episode(scenario, seed)
    out_dir = Path(out)
    png = out_dir / f"demo_{scenario}_seed{seed}.png"
    plot_episode(run, png, f"fleetbench demo: scripted policy on {scenario} (seed {seed})")
    metrics = dict(run["metrics"], scenario=scenario, seed=seed, terminated=run["terminated"], picture=str(png),
                   final_battery=[round(float(b), 4) for b in run["final_battery"]],
                   stopped_at_reserve=int(run["at_reserve"].sum()), lost=int(run["lost"].sum()))
    atomic_write_text(out_dir / f"demo_{scenario}_seed{seed}.json", json.dumps(metrics, indent=2) + "\n")
    return metrics
