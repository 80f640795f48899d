"""A newcomer's two plugins, each one file and an entry point, in a temporary package: a scenario
built on navigation through its public hooks, and a Lagrangian arm that the report places in its
Lagrangian rows from the traits its runs record, with no edit to fleetbench."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).parents[1]

SCENARIO = '''
from dataclasses import dataclass

import numpy as np

from fleetbench.common import need
from fleetbench.scenarios import NavigationConfig, NavigationEnv, register_family, spaced_points


@dataclass(frozen=True)
class CornerConfig(NavigationConfig):
    corner: float = 0.4  # m: the goals lie within this of the box's upper right corner

    def validate(self) -> None:
        super().validate()
        need(self, 0.2 <= self.corner <= 1.0, "corner", "in [0.2, 1] (metres)")


@register_family("corner", CornerConfig, sizes=(3,))
class CornerEnv(NavigationEnv):
    """Navigation whose goals crowd one corner: only the layout hook differs."""

    def sample_layout(self, rng):
        n, hx, hy = self.num_agents, *self.config.spawn_half_extent
        lo = np.array([hx - self.config.corner, hy - self.config.corner])
        while True:
            goals = spaced_points(rng.uniform(lo, [hx, hy], size=(64 * n, 2)), n, self.config.min_spacing)
            starts = spaced_points(rng.uniform([-hx, -hy], [0.0, 0.0], size=(64 * n, 2)), n, self.config.min_spacing)
            if goals is not None and starts is not None:
                return starts, goals, rng.uniform(-np.pi, np.pi, size=n)
'''

LAGRANGIAN = '''
from dataclasses import dataclass

from fleetbench.algorithms import MAPPOLag, MAPPOLagConfig, register_algorithm


@dataclass(frozen=True)
class MyLagConfig(MAPPOLagConfig):
    lambda_lr: float = 0.5


@register_algorithm("my-lag", MyLagConfig)
class MyLag(MAPPOLag):
    """A Lagrangian a user wrote: OmniSafe's multiplier, faster."""
'''


def _plugin(tmp: Path, module: str, group: str, name: str, code: str) -> dict:
    """One file and an entry point: what `pip install -e` of the plugin would leave on the path."""
    (tmp / f"{module}.py").write_text(textwrap.dedent(code))
    dist = tmp / f"{module}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module}\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[{group}]\n{name} = {module}\n")
    return {**os.environ, "PYTHONPATH": f"{tmp}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}


def _fleetbench(env: dict, *args: str, cwd=ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fleetbench", *args], capture_output=True, text=True, env=env, cwd=cwd)


def test_a_scenario_plugin_is_one_file_on_the_public_hooks(tmp_path):
    env = _plugin(tmp_path, "corner_plugin", "fleetbench.scenarios", "corner", SCENARIO)
    code = ("from fleetbench import scenarios; import numpy as np\n"
            "e = scenarios.make('corner-n3', num_envs=2, seed=0); r = e.reset()\n"
            "assert (e.goals[..., 0] >= 1.25 - 0.4 - 1e-9).all() and (e.poses[..., 0] <= 0).all()\n"
            "r = e.step(np.ones((2, 3), int)); print(r.obs.shape, e.spec.env_version)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["(2,", "3,", "9)", "2"]  # navigation's observation at N = 3 (6 + N); v2 episodes
    p = _fleetbench(env, "train", "--algo", "mappo", "--scenario", "corner-n3", "--steps", "1", "--set", "env.corner=5")
    assert p.returncode == 2 and p.stderr.strip() == "fleetbench: error: corner: must be in [0.2, 1] (metres), got 5.0"


def test_a_lagrangian_plugin_lands_in_the_reports_lagrangian_rows(tmp_path):
    (pkg := tmp_path / "pkg").mkdir()
    env = _plugin(pkg, "my_lag", "fleetbench.algorithms", "my-lag", LAGRANGIAN)
    tiny = ["--set=num_envs=2", "--set=rollout_steps=10", "--set=chunk_length=5", "--set=hidden=16",
            "--set=ppo_epochs=1", "--set=num_minibatches=2", "--set=train.eval_envs=2", "--set=train.eval_every=0.5", "--set=train.eval_min_steps=0",
            "--set=train.torch_threads=1", "--set=precision=fp32", "--set=env.horizon=10"]
    runs = tmp_path / "runs"
    for algo in ("my-lag", "mappo"):
        for seed in (0, 1):
            p = _fleetbench(env, "train", "--algo", algo, "--scenario", "navigation-scarce-n4", "--seed", str(seed),
                            "--steps", "40", "--quiet", "--out", str(runs / algo / "navigation-scarce-n4" / f"seed{seed}"),
                            *tiny)
            assert p.returncode == 0, p.stderr
    cfg = json.loads((runs / "my-lag" / "navigation-scarce-n4" / "seed0" / "config.json").read_text())
    assert cfg["traits"] == {"constraint": "lagrangian", "uses_mask": False, "uses_cost": True}
    p = _fleetbench(env, "figures", "--runs", str(runs), "--out", str(tmp_path / "fig"))
    assert p.returncode == 0, p.stderr
    lag = (tmp_path / "fig" / "table_lagrangian_runs.md").read_text()
    assert "my-lag" in lag and "mappo |" not in lag
    vs = (tmp_path / "fig" / "table_masking_vs_lagrangian.md").read_text()
    assert "my-lag" in vs.splitlines()[2] and "| mappo" not in vs.splitlines()[2]  # a constraint arm; MAPPO is not
