"""``fleetbench bench peer --onpolicy CHECKOUT``: end-to-end training speed against the reference
implementation itself, marlbenchmark/on-policy's rMAPPO on MPE simple_spread with 7 agents, at the
paper's configuration (16 envs x 100 steps, hidden 256, 10 epochs x 4 minibatches, chunks of 10,
recurrent actor and critic), float32, the same torch threads.

Given a checkout of on-policy by path, it makes a virtual environment of its own for it (the
checkout's code, this machine's torch wheel and the few packages its MPE training imports), then
runs interleaved rounds of four processes: ours and theirs, each for ``short`` and ``long`` env
steps. Each side's rate is (long - short) / (wall(long) - wall(short)): start-up, imports and a
final evaluation cancel, what remains is what each additional update costs end to end (rollout,
update, and on-policy's own per-update model saving and logging). Rerun it on every new CPU kind.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fleetbench.common import ConfigError

#: what on-policy's MPE training imports beyond torch; numpy < 2 for gym 0.26's np.bool8
PEER_PACKAGES = ("numpy<2", "gym==0.26.2", "wandb", "tensorboardX", "setproctitle", "imageio", "absl-py", "seaborn", "six")


def ensure_venv(checkout: Path, venv: Path, echo=print) -> Path:
    """The peer's python, in ``venv`` (made and filled once; a marker file says it is complete)."""
    import torch

    py = venv / "bin" / "python"
    marker = venv / ".fleetbench-peer-ready"
    if marker.exists():
        return py
    echo(f"making {venv} for on-policy (torch {torch.__version__.split('+')[0]}, {', '.join(PEER_PACKAGES)})")
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = [str(py), "-m", "pip", "install", "-q"]
    subprocess.run(pip + [f"torch=={torch.__version__.split('+')[0]}", *PEER_PACKAGES], check=True)
    subprocess.run(pip + ["--no-deps", "-e", str(checkout)], check=True)
    marker.write_text("ok\n")
    return py


def _onpolicy_cmd(py: Path, checkout: Path, steps: int, threads: int, seed: int) -> list[str]:
    return [str(py), str(checkout / "onpolicy" / "scripts" / "train" / "train_mpe.py"), "--env_name", "MPE",
            "--algorithm_name", "rmappo", "--experiment_name", "fleetbench-peer", "--scenario_name", "simple_spread",
            "--num_agents", "7", "--num_landmarks", "7", "--seed", str(seed), "--n_training_threads", str(threads),
            "--n_rollout_threads", "16", "--episode_length", "100", "--num_env_steps", str(steps),
            "--ppo_epoch", "10", "--num_mini_batch", "4", "--hidden_size", "256", "--data_chunk_length", "10",
            "--use_wandb"]  # a store_false flag: passing it turns Weights & Biases off (tensorboardX logs)


def _ours_cmd(steps: int, threads: int, seed: int, out: Path) -> list[str]:
    return [sys.executable, "-m", "fleetbench", "train", "--algo", "sea-mappo", "--scenario", "navigation-n7",
            "--seed", str(seed), "--steps", str(steps), "--out", str(out), "--quiet", "--set", "precision=fp32",
            "--set", f"train.torch_threads={threads}"]


def _wall(cmd: list[str], cwd: Path, env: dict) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"`{' '.join(cmd[:3])} ...` failed: {(proc.stderr or proc.stdout).strip()[-600:]}")
    return time.perf_counter() - t0


def bench_peer(checkout: str, venv: str | None = None, rounds: int = 3, short: int = 3_200, long: int = 9_600,
               threads: int = 2, seed: int = 1, work: str | None = None, echo=print) -> dict:
    import tempfile

    from fleetbench.common.hardware import cpu_description, cpu_summary

    root = Path(checkout).resolve()
    if not (root / "onpolicy" / "scripts" / "train" / "train_mpe.py").is_file():
        raise ConfigError(f"onpolicy: {root} is not a checkout of marlbenchmark/on-policy "
                          "(no onpolicy/scripts/train/train_mpe.py)")
    if not long > short > 0:
        raise ConfigError(f"steps: long ({long}) must exceed short ({short}) > 0")
    py = ensure_venv(root, Path(venv) if venv else root / ".fleetbench-peer-venv", echo)
    cpu = cpu_description()
    echo(f"CPU: {cpu_summary(cpu)}; "
         f"{threads} torch thread(s), fp32; {short:,} and {long:,} env steps per side, {rounds} interleaved rounds")
    # each side at its own default: ours sets OMP_WAIT_POLICY=PASSIVE itself (docs/performance.md,
    # "Threads"), on-policy runs with OpenMP's default wait
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"} | {"WANDB_MODE": "disabled"}
    walls: dict[str, dict[int, list[float]]] = {"fleetbench": {short: [], long: []}, "on-policy": {short: [], long: []}}
    with tempfile.TemporaryDirectory(dir=work) as tmp:
        for r in range(rounds):
            for steps in (short, long):
                walls["fleetbench"][steps].append(_wall(_ours_cmd(steps, threads, seed, Path(tmp) / f"ours-{r}-{steps}"),
                                                        Path.cwd(), env))
                walls["on-policy"][steps].append(_wall(_onpolicy_cmd(py, root, steps, threads, seed), Path(tmp), env))
            rates = {k: (long - short) / (v[long][-1] - v[short][-1]) for k, v in walls.items()}
            echo(f"  round {r + 1}: fleetbench {rates['fleetbench']:.0f} env-steps/s, on-policy {rates['on-policy']:.0f} "
                 f"({rates['fleetbench'] / rates['on-policy']:.2f}x)")
    per_round = {k: [(long - short) / (b - a) for a, b in zip(v[short], v[long])] for k, v in walls.items()}
    ratios = [a / b for a, b in zip(per_round["fleetbench"], per_round["on-policy"])]
    echo(f"median: fleetbench {np.median(per_round['fleetbench']):.0f}, on-policy {np.median(per_round['on-policy']):.0f} "
         f"env-steps/s; ratio {np.median(ratios):.2f}x (rounds: {' '.join(f'{x:.2f}' for x in ratios)})")
    return {"cpu": cpu, "threads": threads, "short": short, "long": long, "walls": walls, "rates": per_round,
            "ratio_per_round": ratios, "ratio_median": float(np.median(ratios))}
