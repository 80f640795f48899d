"""Train a BenchMARL algorithm on a fleetbench scenario, then evaluate its greedy policy with
fleetbench's own protocol (64 test episodes, the same layouts as ``fleetbench train`` evaluates on
for that seed), so that BenchMARL's numbers sit beside ours at equal env steps.

    python -m fleetbench_benchmarl.run --algorithm mappo --task navigation-n4 --frames 32000 --seed 0 \
        --out runs/benchmarl/mappo-s0          # -> result.json (+ BenchMARL's own folder and CSV logs)

Every BenchMARL hyperparameter keeps its YAML default except the batch shape (``--envs`` x the
scenario's 100-step horizon per collection, as fleetbench's 16 x 100) and, where a flag is given,
``--lr``. ``result.json`` records all of them.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ALGORITHMS = ("mappo", "ippo", "qmix", "vdn", "iql")
EVAL_SEED_OFFSET = 1_000_003  # bench.config.TrainerConfig.eval_seed: the layouts fleetbench evaluates on


def _algorithm_config(name: str):
    import benchmarl.algorithms as A

    cls = {"mappo": A.MappoConfig, "ippo": A.IppoConfig, "qmix": A.QmixConfig, "vdn": A.VdnConfig,
           "iql": A.IqlConfig}[name]
    return cls.get_from_yaml()


def greedy_eval(policy, scenario: str, seed: int, episodes: int = 64, task_config: dict | None = None) -> dict:
    """Each of ``episodes`` environments runs one greedy episode; the mean of its episode metrics."""
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from fleetbench_benchmarl import DEFAULT_CONFIG
    from fleetbench.scenarios.torchrl_env import FleetTorchRLEnv

    config = {**DEFAULT_CONFIG, **(task_config or {})}
    weights = config.pop("reward")
    env = FleetTorchRLEnv(scenario, num_envs=episodes, seed=seed + EVAL_SEED_OFFSET, weights=weights,
                          state="global", **config)
    td = env.reset()
    first: dict[str, np.ndarray] = {}
    seen = np.zeros(episodes, dtype=bool)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(env.env.config.horizon):
            td = env.step(policy(td))
            nxt = td["next"]
            done = nxt["done"].squeeze(-1).numpy()
            new = done & ~seen
            for k in env.metric_names:
                v = nxt["episode", k].squeeze(-1).numpy()
                first.setdefault(k, np.zeros(episodes))[new] = v[new]
            seen |= done
            if seen.all():
                break
            td = env.step_mdp(td)
    assert seen.all(), "every test episode ends within the horizon"
    return {k: float(np.mean(v)) for k, v in first.items()}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algorithm", choices=ALGORITHMS, default="mappo", help="BenchMARL algorithm")
    ap.add_argument("--task", default="navigation-n4", help="fleetbench scenario (FleetbenchTask member)")
    ap.add_argument("--frames", type=int, default=32_000, help="env steps (frames) to train")
    ap.add_argument("--seed", type=int, default=0, help="seed")
    ap.add_argument("--envs", type=int, default=16, help="environments per collection (x the 100-step horizon)")
    ap.add_argument("--lr", type=float, default=None, help="learning rate (default: BenchMARL's YAML value)")
    ap.add_argument("--mask", default="off", help="the scenario's safety mask (fleetbench env.mask)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: the usable cores, at most 2)")
    ap.add_argument("--eval-episodes", type=int, default=64, help="greedy test episodes at the end")
    ap.add_argument("--out", default="runs/benchmarl/run", help="output folder (result.json)")
    ap.add_argument("--exp", action="append", default=[], metavar="KEY=VALUE",
                    help="a BenchMARL ExperimentConfig field, e.g. on_policy_n_minibatch_iters=2 (repeatable)")
    args = ap.parse_args(argv)

    import torch
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    from fleetbench_benchmarl import FleetbenchTask

    torch.set_num_threads(args.threads or max(1, min(2, len(os.sched_getaffinity(0)))))
    member = args.task.upper().replace("-", "_")
    if member not in FleetbenchTask.__members__:
        raise SystemExit(f"task: unknown {args.task!r}; choices: "
                         f"{', '.join(m.lower().replace('_', '-') for m in FleetbenchTask.__members__)}")
    task_config = {"mask": args.mask}
    task = FleetbenchTask[member].get_task(task_config)
    horizon = 100
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    cfg = ExperimentConfig.get_from_yaml()
    batch = args.envs * horizon
    cfg.max_n_frames = args.frames
    cfg.prefer_continuous_actions = False
    cfg.on_policy_collected_frames_per_batch = cfg.off_policy_collected_frames_per_batch = batch
    cfg.on_policy_n_envs_per_worker = cfg.off_policy_n_envs_per_worker = args.envs
    cfg.evaluation = False  # fleetbench's protocol evaluates at the end (greedy_eval)
    cfg.render = False
    cfg.loggers = ["csv"]
    cfg.create_json = False
    cfg.checkpoint_at_end = False
    cfg.save_folder = str(out)
    if args.lr is not None:
        cfg.lr = args.lr
    for pair in args.exp:
        key, _, value = pair.partition("=")
        if not hasattr(cfg, key):
            raise SystemExit(f"exp: ExperimentConfig has no field {key!r}")
        setattr(cfg, key, type(getattr(cfg, key))(value) if getattr(cfg, key) is not None else value)
    algo_cfg = _algorithm_config(args.algorithm)
    exp = Experiment(task=task, algorithm_config=algo_cfg, model_config=MlpConfig.get_from_yaml(),
                     critic_model_config=MlpConfig.get_from_yaml(), seed=args.seed, config=cfg)
    t0 = time.perf_counter()
    exp.run()
    wall = time.perf_counter() - t0
    metrics = greedy_eval(exp.policy, task.scenario, args.seed, args.eval_episodes, task_config)
    result = {"algorithm": f"benchmarl-{args.algorithm}", "task": task.scenario, "seed": args.seed,
              "frames": int(exp.total_frames), "wall_s": wall, "eval_episodes": args.eval_episodes,
              "lr": cfg.lr, "frames_per_batch": batch, "mask": args.mask, "experiment_overrides": args.exp,
              "greedy": metrics,
              "collection_log": _collection_log(out)}
    tmp = out / ".result.json.tmp"
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    os.replace(tmp, out / "result.json")
    print(json.dumps({k: result[k] for k in ("algorithm", "task", "seed", "frames", "wall_s")} | metrics))
    return result


def _collection_log(out: Path) -> dict:
    """BenchMARL's CSV scalars of our metrics (collection/fleetbench/*): the last value of each."""
    last = {}
    for f in out.rglob("*.csv"):
        if "fleetbench" in f.name:
            rows = [line.split(",") for line in f.read_text().splitlines() if line.strip()]
            if rows:
                last[f.stem] = float(rows[-1][-1])
    return last


if __name__ == "__main__":
    main()
