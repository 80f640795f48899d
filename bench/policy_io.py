"""Loading a trained policy from a run directory: ``fleetbench eval`` and ``fleetbench render``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from fleetbench import scenarios
from fleetbench.algorithms import algorithm_config
from fleetbench.common import ConfigError, atomic_write, atomic_write_text
from fleetbench.common.rundir import CHECKPOINT_FORMAT, RunDir, counters_problem, upgrade_checkpoints
from .identity import RunSpec, load_run
from .config import TrainerConfig
from .trainer import build
from .evaluation import evaluate_policy


PRETRAINED = Path(__file__).with_name("pretrained")
#: Algorithm config fields of older runs that now live elsewhere, ignored when a run is loaded:
#: env_mask (the scenario's mask, recorded in env_overrides) and survival_bonus_to_horizon (the
#: terminal value follows the scenario's absorbing terms since environment v2).
_RETIRED_ALGO_FIELDS = ("env_mask", "survival_bonus_to_horizon")


def resolve_run(run: str | Path) -> Path:
    """A run directory, or ``pretrained:SCENARIO`` for a policy shipped with the package."""
    run = str(run)
    if run.startswith("pretrained:"):
        name = run.split(":", 1)[1]
        d = PRETRAINED / name
        if "/" in name or "\\" in name or name in ("", ".", "..") or not RunDir(d).slim:  # never outside the package
            have = sorted(p.name for p in PRETRAINED.glob("*") if RunDir(p).slim)
            raise ConfigError(f"run: no shipped policy {run!r}; shipped: {', '.join('pretrained:' + h for h in have)}")
        return d
    return Path(run)


def load_policy(run_dir: str | Path, device: str = "cpu"):
    """(spec, algo, checkpoint) restored from a run's newest checkpoint or a shipped policy: the
    newest one that loads and fits, as training resumes (a corrupt newer one falls back with a warning)."""
    rd = RunDir(resolve_run(run_dir))
    if rd.slim:
        meta = rd.read_config()
        if meta is None:
            raise ConfigError(f"run: {rd.config_path} is missing")
    else:
        meta, _ = load_run(rd.path)
    try:
        algo_fields = {k: v for k, v in meta["algo_config"].items() if k not in _RETIRED_ALGO_FIELDS}
        spec = RunSpec(meta["algo"], meta["scenario"], meta["seed"], algorithm_config(meta["algo"], **algo_fields),
                       dict(meta["env_overrides"]), TrainerConfig(**meta["trainer_config"]))
    except (KeyError, TypeError, AttributeError, ValueError) as exc:
        raise ConfigError(f"run: {rd.config_path} is not a fleetbench run config ({type(exc).__name__}: "
                          f"{exc})") from None
    env, algo = build(spec, device)

    def fit(ck: dict, path: Path) -> None:
        problem = counters_problem(ck, ("update", "env_steps"))  # what eval, render and export report
        if problem:
            raise ConfigError(f"checkpoint: {path} {problem}")
        try:
            if rd.slim:
                algo.actor.load_state_dict(ck["actor"])
            else:
                algo.load_state_dict(ck["algo"])
        except (KeyError, TypeError, RuntimeError, ValueError) as exc:
            raise ConfigError(f"checkpoint: {path} does not fit this run's networks ({type(exc).__name__})") from None

    ck, _ = rd.load_checkpoint(spec.scenario, env.num_agents, accept=fit)
    return spec, algo, ck


def save_slim(run_dir: str | Path, dest: str | Path) -> Path:
    """A run's actor, config and counters only (what eval, render and export need): a shippable policy."""
    spec, algo, ck = load_policy(run_dir)
    payload = {"format": CHECKPOINT_FORMAT, "scenario": ck["scenario"], "num_agents": ck["num_agents"],
               "algo_name": ck["algo_name"], "actor": algo.actor.state_dict(), "counters": ck["counters"],
               "last_eval": ck.get("last_eval")}
    meta = dict(RunDir(resolve_run(run_dir)).read_config(), source_run=str(run_dir))
    return RunDir(dest).write_slim(meta, payload)


def eval_run(run_dir: str | Path, episodes: int = 64, seed: int = 12345, device: str = "cpu",
             out: str | Path | None = None, write: bool = True) -> dict:
    """Greedy evaluation; with ``write`` the result, its per-episode metrics and their spread (std,
    95% interval of the mean) go to ``out`` (default: RUN/eval.json, or eval_<scenario>.json in the
    current folder for a shipped policy). The path written is in the result's ``written``."""
    spec, algo, ck = load_policy(run_dir, device)
    env = scenarios.make(spec.scenario, num_envs=episodes, seed=seed, **spec.env_overrides)
    from fleetbench.common.progress import Progress

    bar = Progress(f"eval {spec.scenario}", env.config.horizon, unit="RL step", every_s=10)
    res = evaluate_policy(algo, env, list(env.env_seeds), per_episode=True, progress=bar)
    bar.close(finished=True)  # every episode has ended, at the horizon or before
    per = res.pop("per_episode")
    spread = {}
    for k, v in per.items():
        a = np.asarray(v, dtype=float)
        sd = float(a.std(ddof=1)) if len(a) > 1 else 0.0
        half = 1.96 * sd / np.sqrt(len(a))
        spread[k] = {"std": sd, "ci95": [float(a.mean() - half), float(a.mean() + half)]}
    result = {"run": str(run_dir), "algo": spec.algo, "scenario": spec.scenario,
              "checkpoint_update": ck["counters"]["update"], "env_steps": ck["counters"]["env_steps"],
              "episodes": episodes, "seed": seed, "precision": getattr(spec.algo_cfg, "precision", None), **res}
    if write:
        if out is None:
            out = (Path(f"eval_{spec.scenario}.json") if str(run_dir).startswith("pretrained:")
                   else resolve_run(run_dir) / "eval.json")
        atomic_write_text(out, json.dumps({**result, "spread": spread, "per_episode": per}, indent=2, default=float) + "\n")
        result["written"] = str(out)
    return result


def render_run(run_dir: str | Path, out: str | None = None, seed: int = 0) -> str:
    """One greedy episode: trajectories (left) and battery levels (right), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    spec, algo, ck = load_policy(run_dir)
    env = scenarios.make(spec.scenario, num_envs=1, seed=seed, **spec.env_overrides)
    n = env.num_agents
    policy = algo.policy(1)
    r = env.reset()
    from fleetbench.scenarios.render import rgb_frame

    goals = env.goals[0].copy()
    cfg, arena = env.config, env.fleet.c.arena
    traj, bats = [env.poses[0, :, :2].copy()], [env.battery[0].copy()]
    frames = [rgb_frame(env.poses[0], goals, env.battery[0], env.lost[0], arena, cfg.b_crit, cfg.b_mask)]
    lost = env.lost[0].copy()
    from fleetbench.common.progress import Progress

    bar = Progress(f"render {spec.scenario}", env.config.horizon, unit="RL step", every_s=10)
    while True:
        r = env.step(policy(r))
        bar.update(len(traj))
        if r.info["done"][0]:
            traj.append(r.info["final_poses"][0, :, :2])
            bats.append(r.info["final_battery"][0])
            ep = {k: float(v[0]) for k, v in r.info["episode"].items() if k != "done"}
            parked_end, lost_end = r.info["parked"][0], r.info["lost"][0]
            b = r.info["final_battery"][0]
            frames.append(rgb_frame(r.info["final_poses"][0], goals, b, lost | (b < cfg.b_crit), arena, cfg.b_crit, cfg.b_mask))
            break
        traj.append(env.poses[0, :, :2].copy())
        bats.append(env.battery[0].copy())
        lost = env.lost[0].copy()
        frames.append(rgb_frame(env.poses[0], goals, env.battery[0], lost, arena, cfg.b_crit, cfg.b_mask))
    bar.update(len(traj) - 1)  # the steps the episode took (traj holds the start too)
    bar.close(finished=True)  # an episode that ends early says 100%, not an ETA
    traj, bats = np.array(traj), np.array(bats)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [1.6, 1]})
    ax.add_patch(Rectangle((-1.6, -1.0), 3.2, 2.0, fill=False, lw=2))
    colors = plt.cm.tab10(np.arange(n) % 10)
    for i in range(n):
        ax.plot(traj[:, i, 0], traj[:, i, 1], "-", color=colors[i])
        ax.plot(*traj[0, i], "o", color=colors[i], mfc="white", mew=2)
        ax.plot(*traj[-1, i], "o", color=colors[i])
        ax.add_patch(Circle(goals[i], env.config.goal_radius, fill=False, ls="--", color=colors[i]))
        ax.annotate(str(i), traj[0, i], textcoords="offset points", xytext=(4, 4), fontsize=8, color=colors[i])
        ax.annotate(f"g{i}", goals[i], textcoords="offset points", xytext=(4, -10), fontsize=7, color=colors[i])
        bx.plot(bats[:, i], color=colors[i], label=f"robot {i}")
    ax.set_aspect("equal")
    from matplotlib.lines import Line2D

    marks = [Line2D([], [], marker="o", ls="none", color="0.3", mfc="white", mew=2, label="start"),
             Line2D([], [], marker="o", ls="none", color="0.3", label="end"),
             Line2D([], [], ls="--", color="0.3", label=f"goal (radius {env.config.goal_radius:g} m)"),
             Line2D([], [], color="0.3", label="path (colour: robot, as on the right)")]
    ax.legend(handles=marks, fontsize=7, loc="upper right")
    ax.set_xlabel("x [m]")  # the demo's units notation
    ax.set_ylabel("y [m]")
    ax.set_xlim(-1.7, 1.7)
    ax.set_ylim(-1.1, 1.1)
    ax.set_title(f"{spec.algo} on {spec.scenario} after {ck['counters']['env_steps']:,} steps (seed {seed})\n"
                 f"goal completion {ep['goal_completion']:.0%} ({int((parked_end & ~lost_end).sum())} of {n} parked "
                 f"at their goals at the end, {int(lost_end.sum())} lost), {int(ep['collisions'])} collisions",
                 fontsize=10)
    cfg = env.config
    bx.axhline(cfg.b_crit, color="red", ls="--", lw=1, label="b_crit")
    bx.axhline(cfg.b_mask, color="orange", ls=":", lw=1, label="b_mask")
    bx.set_xlabel("RL step")
    bx.set_ylabel("battery")
    bx.set_ylim(0, 1.02)
    bx.set_title("battery per robot")
    bx.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path = Path(out) if out else (Path(f"render_{str(run_dir).split(':')[-1]}_seed{seed}.png")
                                  if str(run_dir).startswith("pretrained:") else Path(run_dir) / f"render_seed{seed}.png")
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    gif = path.with_suffix(".gif")
    _write_gif(gif, label_frames(frames, f"{spec.algo} on {spec.scenario}, seed {seed}", env.config.horizon, n), fps=10)
    return str(path)


def label_frames(frames: list[np.ndarray], title: str, horizon: int, n: int, scale: int = 2) -> list[np.ndarray]:
    """The render's frames, enlarged ``scale`` times (nearest neighbour: the discs stay crisp), with a
    header (the title and "step t / horizon"), a key to the colours, and each battery bar's robot
    index under it (Pillow's built-in font: no font files needed)."""
    from PIL import Image, ImageDraw

    out = []
    for t, f in enumerate(frames):
        h, w = f.shape[:2]
        big = Image.fromarray(f).resize((w * scale, h * scale), Image.NEAREST)
        canvas = Image.new("RGB", (w * scale, h * scale + 44), "white")
        canvas.paste(big, (0, 30))
        d = ImageDraw.Draw(canvas)
        d.text((6, 3), f"{title}    step {t} / {horizon}", fill="black")
        d.text((6, 16), "disc: robot, green full -> red at b_crit, grey lost; cross: its goal; "
                        "bars: battery (red line b_crit, orange b_mask)", fill=(90, 90, 90))
        bw = max(2, w // max(n, 1)) * scale
        for i in range(n):  # robot indices under the battery bars
            d.text((i * bw + bw // 2 - 3, 30 + h * scale + 2), str(i), fill="black")
        out.append(np.asarray(canvas))
    return out


def _write_gif(path: Path, frames: list[np.ndarray], fps: int = 10) -> None:
    """An animated GIF of [H, W, 3] uint8 frames (Pillow, which matplotlib already needs)."""
    from PIL import Image

    imgs = [Image.fromarray(f) for f in frames]

    def w(tmp: str) -> None:
        imgs[0].save(tmp, format="GIF", save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)

    atomic_write(path, w)


if __name__ == "__main__":  # python -m fleetbench.bench.policy_io slim RUN_DIR DEST | upgrade RUN_DIR
    if len(sys.argv) == 4 and sys.argv[1] == "slim":
        print(save_slim(sys.argv[2], sys.argv[3]))
    elif len(sys.argv) == 3 and sys.argv[1] == "upgrade":
        print("\n".join(upgrade_checkpoints(sys.argv[2])))
    else:
        sys.exit("usage: python -m fleetbench.bench.policy_io slim RUN_DIR DEST | upgrade RUN_DIR (trusted runs only)")
