"""``fleetbench list``: registered scenarios (and algorithms) with their config fields."""

from __future__ import annotations

import dataclasses
import os


def add(sub, algos: list[str], scens: list[str]) -> None:
    ls = sub.add_parser("list", help="registered scenarios (and algorithms) with their config fields")
    ls.set_defaults(func=run)


def run(args) -> int:
    from fleetbench import scenarios
    from fleetbench.algorithms import algorithm_config, algorithm_names

    from fleetbench.bench.config import TrainerConfig

    def line(name, cfg):
        print(f"  {name}: " + ", ".join(f"{f.name}={getattr(cfg, f.name)!r}" for f in dataclasses.fields(cfg)))

    print("algorithms (override with --set KEY=VALUE):")
    for name in algorithm_names():
        line(name, algorithm_config(name))
    print("scenarios (override with --set env.KEY=VALUE):")
    for name in scenarios.scenario_names():
        line(name, scenarios.scenario_config(name))
    print("trainer (override with --set train.KEY=VALUE):")
    line("train", TrainerConfig())
    from fleetbench.common.hardware import resolve_precision

    print(f"precision='auto' resolves to {resolve_precision('auto', 'cpu')!r} on this machine's CPU"
          + (f", {resolve_precision('auto', 'cuda')!r} with --device cuda" if _cuda_available() else "")
          + " (a run records the resolved value)")
    return 0


def _cuda_available() -> bool:
    if not (os.path.exists("/proc/driver/nvidia") or os.path.exists("/dev/nvidia0")):
        return False  # no NVIDIA driver: no need to import torch (about a second) to know
    import torch

    return torch.cuda.is_available()
