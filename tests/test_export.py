"""Deploy path: the exported testbed script, its numpy actor and predictor, the local runner."""

import ast
import importlib.util
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fleetbench import scenarios
from fleetbench.bench.export import SHIM, TEMPLATE, export_policy
from fleetbench.bench.export import testbed_run as run_testbed
from fleetbench.bench.policy_io import load_policy
from fleetbench.bench.identity import resolve
from fleetbench.bench.trainer import train
from fleetbench.scenarios import ConfigError

ROOT = Path(__file__).resolve().parents[1]
TINY = {"num_envs": "2", "rollout_steps": "10", "chunk_length": "5", "hidden": "16", "ppo_epochs": "1",
        "num_minibatches": "2", "train.eval_envs": "2", "train.torch_threads": "1", "precision": "fp32"}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "sea"
    train(resolve("sea-mappo", "navigation-n4", 0, TINY), 40, out, progress=False, echo=lambda s: None)
    return out


@pytest.fixture(scope="module")
def template():
    """The script imported against the shim, even where the official ``rps`` is installed (and
    perhaps already imported by another test): its modules are set aside and restored."""
    official = {k: sys.modules.pop(k) for k in list(sys.modules) if k == "rps" or k.startswith("rps.")}
    sys.path.insert(0, str(SHIM))
    try:
        spec = importlib.util.spec_from_file_location("fleetbench_export_main", TEMPLATE)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(SHIM))
        for k in [k for k in sys.modules if k == "rps" or k.startswith("rps.")]:
            del sys.modules[k]
        sys.modules.update(official)
    assert str(SHIM) in mod.robotarium.__file__
    return mod


ALLOWED = {"numpy", "json", "os", "math", "sys", "rps.robotarium", "rps.utilities.barrier_certificates",
           "rps.utilities.controllers", "rps.utilities.transformations", "rps.utilities.misc"}


def test_main_py_imports_only_numpy_stdlib_and_rps():
    tree = ast.parse(TEMPLATE.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            names.add(node.module)
    assert names <= ALLOWED, names - ALLOWED
    assert not any(n.startswith(("torch", "scenarios", "algorithms", "bench")) for n in names)


def test_numpy_actor_matches_torch_over_whole_episodes(tiny_run, tmp_path, template):
    spec, algo, _ = load_policy(tiny_run)
    export_policy(str(tiny_run), tmp_path / "exp")
    _, w = template.load_policy(tmp_path / "exp" / "policy.npz")
    actor = template.Actor(w)
    env = scenarios.make(spec.scenario, num_envs=1, seed=3, **spec.env_overrides)
    n = env.num_agents
    rng = np.random.default_rng(0)
    for episode in range(2):
        r = env.reset()
        algo.reset_hidden(n)
        h = np.zeros((n, actor.hidden))
        starts = torch.ones(n)
        for t in range(60):
            obs, state = algo.view(r.obs, r.state)
            with torch.no_grad():
                logits_t, algo.h_actor = algo.actor.step(obs, algo.h_actor * (1 - starts)[:, None])
            mask = r.action_mask[0]
            p_torch = torch.softmax(logits_t.masked_fill(~torch.from_numpy(mask), -1e9), -1).double().numpy()
            logits_n, h = actor.step(obs.double().numpy(), h)
            p_np = template.masked_probs(logits_n, mask)
            np.testing.assert_allclose(p_np, p_torch, atol=1e-5)
            starts = torch.zeros(n)
            r = env.step(rng.integers(0, 5, size=(1, n)))
            if r.info["done"][0]:
                break


def test_numpy_predictor_in_the_script_matches_torch(tmp_path, tiny_run, template):
    from fleetbench.scenarios.energy import features_from_telemetry, generate_telemetry, load_predictor

    export_policy(str(tiny_run), tmp_path / "exp")
    cfg, w = template.load_policy(tmp_path / "exp" / "policy.npz")
    pred = template.Predictor(w, cfg["p_max"])
    x, _ = features_from_telemetry(generate_telemetry(robots=2, samples_per_trial=200, seed=9))
    with torch.no_grad():
        ref = load_predictor()(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(pred(x), np.clip(ref, 0, cfg["p_max"]), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("mode", ["paper", "invariant"])
def test_script_mask_matches_the_simulator(tmp_path, tiny_run, template, mode):
    """Over random poses and batteries near the limits, mid-episode: the same decisions."""
    export_policy(str(tiny_run), tmp_path / "exp")
    cfg, w = template.load_policy(tmp_path / "exp" / "policy.npz")
    cfg["mask"] = mode
    cfg["reserve_mWit"] = scenarios.make("navigation-n4", mask=mode)._battery.reserve_mWit.tolist()
    pred = template.Predictor(w, cfg["p_max"])
    env = scenarios.make("navigation-n4", num_envs=1, seed=0, mask=mode)
    env.reset()
    clf = __import__("fleetbench.scenarios.robotarium", fromlist=["x"]).create_clf_unicycle_position_controller()
    rng = np.random.default_rng(0)
    decided = 0
    for t in (0, 40, 97):
        env.t[:] = t
        env.poses[0, :, 2] = rng.uniform(-np.pi, np.pi, 4)  # moves that start by turning
        env.battery[0] = rng.uniform(0.15, 0.20, 4)
        sim_mask = env.action_mask()[0]
        bat = template.Battery(cfg, pred, 4)
        bat.level[:] = env.battery[0]
        script_mask = bat.mask(env.poses[0].T, t, np.zeros(4, bool), clf)
        assert (script_mask == sim_mask).all(), (t, script_mask, sim_mask)
        decided += int((~sim_mask[:, 1:]).any(axis=1).sum() - (env.battery[0] < cfg["b_mask"]).sum())
    assert decided > 0  # the predictive part, not only the threshold, made some of these calls


def test_testbed_run_completes_an_episode_safely(tiny_run, tmp_path):
    export_policy(str(tiny_run), tmp_path / "exp")
    assert sorted(p.name for p in (tmp_path / "exp").iterdir()) == [".fleetbench-export", "main.py", "policy.npz"]
    res = run_testbed(tmp_path / "exp", seed=1, episodes=1)
    assert res["episodes"] == 1 and res["robots"] == 4
    assert res["collisions"] == 0 and res["boundary_violations"] == 0
    assert 0.0 <= res["goal_completion"] <= 1.0 and len(res["final_batteries"][0]) == 4


def test_bad_input(tiny_run, tmp_path):
    with pytest.raises(ConfigError, match="navigation-n4"):
        export_policy(str(tiny_run), tmp_path / "e7", scenario="navigation-n7")
    export_policy(str(tiny_run), tmp_path / "e")
    (tmp_path / "e" / "policy.npz").write_bytes(b"broken")
    with pytest.raises(ConfigError, match="corrupted"):
        run_testbed(tmp_path / "e")
    (tmp_path / "e" / "policy.npz").unlink()
    with pytest.raises(ConfigError, match="policy.npz"):
        run_testbed(tmp_path / "e")
    empty = tmp_path / "unfinished"
    (empty / "checkpoints").mkdir(parents=True)
    (empty / "config.json").write_text(json.dumps({"algo": "sea-mappo"}))
    with pytest.raises(ConfigError, match="no finished checkpoint"):
        export_policy(str(empty), tmp_path / "x")
    with pytest.raises(ConfigError, match="not a fleetbench run"):
        export_policy(str(tmp_path / "nothing"), tmp_path / "x")


def test_script_draws_the_same_layouts_as_the_simulator(template):
    env = scenarios.make("navigation-n7", num_envs=1, seed=0)
    cfg = {"num_agents": 7, "spawn_half_extent": env.config.spawn_half_extent, "min_spacing": env.config.min_spacing}
    a = env.sample_layout(np.random.default_rng(5))
    b = template.sample_layout(np.random.default_rng(5), cfg)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_shipped_policy_loads_evaluates_and_exports(tmp_path):
    from fleetbench.bench.policy_io import eval_run

    res = eval_run("pretrained:navigation-n4", episodes=8, seed=1, write=False)
    assert res["algo"] == "sea-mappo" and res["goal_completion"] >= 0.7 and res["collisions"] == 0
    export_policy("pretrained:navigation-n4", tmp_path / "exp", scenario="navigation-n4")
    out = run_testbed(tmp_path / "exp", seed=2, episodes=1)
    assert out["collisions"] == 0 and out["boundary_violations"] == 0
    with pytest.raises(ConfigError, match="no shipped policy"):
        export_policy("pretrained:navigation-n99", tmp_path / "x")


@pytest.mark.parametrize("scenario", ["navigation-n4", "navigation-n7", "navigation-n14"])
def test_every_shipped_policy_is_there_and_drives_its_fleet(scenario):
    """Every fleet size has a shipped policy, made in the model it runs in (its env overrides), and
    a few greedy episodes reach most goals without a collision (the full check: docs/deploy.md)."""
    from fleetbench.bench.deploy import DEFAULT_RUNS
    from fleetbench.bench.policy_io import eval_run

    assert f"pretrained:{scenario}" in DEFAULT_RUNS
    res = eval_run(f"pretrained:{scenario}", episodes=4, seed=3, write=False)
    assert res["algo"] == "sea-mappo" and res["scenario"] == scenario
    assert res["collisions"] == 0 and res["goal_completion"] >= 0.8 and res["depletion_rate"] <= 0.05
    import json

    from fleetbench.bench.policy_io import resolve_run
    from fleetbench.bench.identity import env_version
    from fleetbench.scenarios.navigation import ENV_VERSION

    meta = json.loads((resolve_run(f"pretrained:{scenario}") / "config.json").read_text())
    assert env_version(meta) == ENV_VERSION  # trained on this environment's episodes, not v1's


def _tree(d):
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_export_never_touches_a_users_files(tiny_run, tmp_path):
    """Into a folder with a user's file, into a run directory and into ``.`` (the CLI, exit 2):
    refused with the one-line error and nothing touched."""
    import subprocess

    user = tmp_path / "user"
    user.mkdir()
    (user / "notes.txt").write_text("mine")
    (user / "main.py").write_text("my own script")
    cases = [(user, tmp_path), (tiny_run, tmp_path), (Path("."), user)]
    for out, cwd in cases:
        target = (cwd / out).resolve()
        before = _tree(target)
        p = subprocess.run([sys.executable, "-m", "fleetbench", "export", "--run", str(tiny_run), "--out", str(out)],
                           cwd=cwd, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert p.returncode == 2, p.stderr
        assert p.stderr.count("\n") == 1 and "out:" in p.stderr and "Traceback" not in p.stderr
        assert _tree(target) == before


def test_export_into_an_empty_folder_or_over_a_previous_export(tiny_run, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    export_policy(str(tiny_run), empty)
    assert sorted(p.name for p in empty.iterdir()) == [".fleetbench-export", "main.py", "policy.npz"]
    export_policy(str(tiny_run), empty)  # a previous export: its own files are replaced
    (empty / "main.py").write_text("edited")
    with pytest.raises(ConfigError, match="edited"):  # but not a user's edit of main.py
        export_policy(str(tiny_run), empty)
    assert (empty / "main.py").read_text() == "edited"
    export_policy(str(tiny_run), empty, force=True)
    assert (empty / "main.py").read_text() == TEMPLATE.read_text()
    # files are readable by others, as ordinary files are (not mkstemp's 0600)
    mode = (empty / "policy.npz").stat().st_mode & 0o777
    assert mode & 0o044 == 0o044 & ~_umask()
    (empty / "extra.txt").write_text("x")
    with pytest.raises(ConfigError, match="extra.txt"):
        export_policy(str(tiny_run), empty)
    assert (empty / "extra.txt").read_text() == "x"


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m
