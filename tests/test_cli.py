"""The command line: the demo writes its picture; bad input is one line and exit code 2."""

import json
import os
import subprocess
import sys

import pytest

from fleetbench.algorithms.config import MAPPOLagConfig
from fleetbench.algorithms.variants import MAPPOLag
from fleetbench.bench.cli import main
from fleetbench.common.rundir import RunDir


def test_demo_writes_metrics_and_png(tmp_path, capsys):
    assert main(["demo", "--scenario", "navigation-n4", "--seed", "0", "--out", str(tmp_path)]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["goal_completion"] == 1.0 and metrics["collisions"] == 0
    png = tmp_path / "demo_navigation-n4_seed0.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("argv,needle", [
    (["demo", "--scenario", "navigation-n99"], "argument --scenario: invalid choice"),
    (["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "-5"], "argument --steps: must be >= 1"),
    (["eval", "--run", "pretrained:navigation-n4", "--episodes", "0"], "argument --episodes: must be >= 1"),
    (["reproduce", "--workers", "-1"], "argument --workers: must be >= 1"),
])
def test_bad_input_exit_code_2_one_line(argv, needle):
    proc = subprocess.run([sys.executable, "-m", "fleetbench", *argv], capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0]


def test_list_shows_scenarios(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "navigation-n4" in out and "navigation-n14" in out and "substeps=30" in out


@pytest.mark.parametrize("argv", [["list"], ["--help"], ["train", "--help"]])
def test_list_and_help_import_neither_torch_nor_numba(argv):
    """They start in well under a second: the registries hold config classes, and algorithm classes
    (built-in and the ippo plugin) are registered by reference, imported when a run is built."""
    code = ("import sys\nfrom fleetbench.bench.cli import main\ntry:\n    main(%r)\nexcept SystemExit:\n    pass\n"
            "print('HEAVY', sorted(m for m in ('torch', 'numba', 'scipy') if m in sys.modules))" % (argv,))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "HEAVY []" in out and ("ippo" in out or argv != ["list"]), out[-300:]


def test_energy_calibrate_orders_capacities(capsys):
    """More capacity: the random policy depletes less and go-to-goal ends higher (docs/energy.md 4)."""
    for drain, caps in (("motion", ["40", "55"]), ("total", ["110", "135"])):
        assert main(["energy", "calibrate", "--drain", drain, "--capacity", *caps, "--episodes", "16"]) == 0
        rows = json.loads(capsys.readouterr().out)["rows"]
        assert [r["capacity_J"] for r in rows] == [float(c) for c in caps]
        assert rows[0]["random_depletion_rate"] > 0.5 > rows[1]["random_depletion_rate"]
        assert rows[0]["go_to_goal_mean_battery"] < rows[1]["go_to_goal_mean_battery"]
        assert all(r["go_to_goal_depletion_events"] == 0 for r in rows)


def _subparsers(parser, path=()):
    """(command path, parser) for every leaf subcommand."""
    import argparse

    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
        return
    for name, sp in subs[0].choices.items():
        yield from _subparsers(sp, path + (name,))


REQUIRED = {"--algo": "mappo", "--scenario": "navigation-n4", "--steps": "10", "--run": "pretrained:navigation-n4",
            "--runs": ".", "export_dir": "x", "name": "mappo"}


def test_every_flag_has_help_and_version_works(capsys):
    from fleetbench.bench.cli import build_parser

    for path, sp in _subparsers(build_parser()):
        for a in sp._actions:
            if a.option_strings and a.dest != "help":
                assert a.help and a.help.strip(), (path, a.option_strings)
        if path == ("train",):
            text = sp.format_help()
            assert "(default: cpu)" in text and "sea-mappo" in text and "navigation-n14" in text
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.startswith("fleetbench ")


def test_every_subcommand_rejects_bad_values_in_one_line(tmp_path, capsys):
    """Walk every subcommand: each integer flag gets 0, -1 and a word, each choice flag an unknown
    name, each output folder an existing file, --device a device that is not there. Every case is
    the one-line error naming the flag, exit 2, and nothing is written."""
    import torch

    from fleetbench.bench.cli import build_parser
    from fleetbench.bench.commands.options import NONNEG, POSITIVE, device_type, out_dir

    afile = tmp_path / "a_file"
    afile.write_text("mine")
    bad_for = {POSITIVE: ["0", "-1", "two"], NONNEG: ["-1", "1.5"], out_dir: [str(afile)]}
    cases = 0
    for path, sp in _subparsers(build_parser()):
        base = list(path)
        for a in sp._actions:
            if a.dest != "help" and not a.option_strings:
                base.append("navigation-n4" if path == ("check", "scenario") else REQUIRED[a.dest])
            elif a.required:
                base += [a.option_strings[0], REQUIRED.get(a.option_strings[0], str(tmp_path / "new"))]
        for a in sp._actions:
            if not a.option_strings or a.dest == "help":
                continue
            values = list(bad_for.get(a.type, []))
            if a.choices is not None:
                values.append("no-such-choice")
            if a.type is device_type:
                values.append("tpu")
                if not torch.cuda.is_available():
                    values.append("cuda")
            for v in values:
                argv = [x for x in base]
                if a.option_strings[0] in argv:  # a required flag: replace its valid value
                    i = argv.index(a.option_strings[0])
                    argv[i + 1] = v
                else:
                    argv += [a.option_strings[0], v]
                with pytest.raises(SystemExit) as e:
                    main(argv)
                err = capsys.readouterr().err.strip().splitlines()
                assert e.value.code == 2 and len(err) == 1, (argv, err)
                assert err[0].startswith("fleetbench: error: argument " + a.option_strings[0]), (argv, err)
                cases += 1
    assert cases > 60
    assert afile.read_text() == "mine" and sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_steps_below_one_update_say_they_were_rounded_up(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "fleetbench", "train", "--algo", "mappo", "--scenario", "navigation-n4",
                           "--steps", "5", "--out", str(tmp_path / "r"), "--quiet", "--set", "num_envs=2",
                           "--set", "rollout_steps=10", "--set", "chunk_length=5", "--set", "hidden=16",
                           "--set", "ppo_epochs=1", "--set", "num_minibatches=2", "--set", "train.eval_envs=2"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "steps: 5 rounded up to 20 (1 update(s)" in proc.stderr
    assert json.loads(proc.stdout)["env_steps"] == 20


def test_eval_writes_per_episode_metrics_and_render_writes_png_and_gif(tmp_path, capsys):
    out = tmp_path / "ev.json"
    assert main(["eval", "--run", "pretrained:navigation-n4", "--episodes", "4", "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().err
    ev = json.loads(out.read_text())
    assert len(ev["per_episode"]["goal_completion"]) == 4 and len(ev["per_episode"]["return"]) == 4
    lo, hi = ev["spread"]["goal_completion"]["ci95"]
    assert lo <= ev["goal_completion"] <= hi
    assert main(["render", "--run", "pretrained:navigation-n4", "--out", str(tmp_path / "r.png")]) == 0
    paths = json.loads(capsys.readouterr().out)
    assert open(paths["png"], "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    assert open(paths["gif"], "rb").read(6) in (b"GIF89a", b"GIF87a")


def test_torch_threads_never_exceed_the_cores_this_process_may_use(monkeypatch):
    from fleetbench.common.hardware import torch_threads, usable_cores

    cores = usable_cores()
    assert cores == len(os.sched_getaffinity(0))
    assert torch_threads(64) == min(64, cores) and torch_threads(1) == 1
    assert torch_threads(0) == cores
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})  # a process pinned to one core
    assert torch_threads(0) == 1 and torch_threads(2) == 1


def test_a_sweep_over_two_values_and_two_seeds_writes_its_figure_and_table(tmp_path):
    """fleetbench sweep through the matrix on tiny budgets; a rerun trains nothing; a different
    grid in the same folder is refused."""
    tiny = ["num_envs=2", "rollout_steps=10", "chunk_length=5", "hidden=16", "ppo_epochs=1", "num_minibatches=2",
            "train.eval_envs=2", "train.eval_every=0.5", "train.eval_min_steps=0", "precision=fp32"]
    cmd = ["sweep", "--algo", "ippo", "--scenario", "navigation-n4", "--grid", "lr=0.0005,0.002", "--seeds", "0", "1",
           "--steps", "20", "--runs", str(tmp_path / "sw"), "--workers", "2"] + [x for t in tiny for x in ("--set", t)]
    p = subprocess.run([sys.executable, "-m", "fleetbench", *cmd], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["ran"] == 4 and (tmp_path / "sw" / "figures" / "sensitivity.png").stat().st_size > 0
    table = (tmp_path / "sw" / "figures" / "sensitivity.md").read_text()
    assert "| 0.0005 |" in table and "| 0.002 |" in table and table.count("| 2 |") == 2
    p = subprocess.run([sys.executable, "-m", "fleetbench", *cmd], capture_output=True, text=True)
    assert p.returncode == 0 and json.loads(p.stdout)["already_done"] == 4
    cmd[cmd.index("lr=0.0005,0.002")] = "lr=0.001,0.002"
    p = subprocess.run([sys.executable, "-m", "fleetbench", *cmd], capture_output=True, text=True)
    assert p.returncode == 2 and "another sweep" in p.stderr
    p = subprocess.run([sys.executable, "-m", "fleetbench", "sweep", "--algo", "ippo", "--grid", "no_such=1,2",
                        "--steps", "20", "--runs", str(tmp_path / "bad")], capture_output=True, text=True)
    assert p.returncode == 2 and "no_such" in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_render_frames_carry_axis_ticks_every_half_metre():
    import numpy as np

    from fleetbench.scenarios.render import PX_PER_M, rgb_frame

    img = rgb_frame(np.zeros((1, 3)) + [1.0, 0.5, 0.0], np.zeros((1, 2)), np.array([0.8]), np.array([False]),
                    (-1.6, 1.6, -1.0, 1.0), 0.15, 0.155)
    cols = np.flatnonzero(img[3].sum(axis=-1) == 0)[1:-1]  # just inside the top border: only ticks are black
    ticks = sorted({round((c + 1) / PX_PER_M - 1.6, 1) for c in cols})  # the x of each tick (2 px wide)
    assert ticks == [-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5], ticks
    assert img[12, int(1.6 * PX_PER_M)].sum() == 0 and img[12, int(1.1 * PX_PER_M)].sum() > 0  # x = 0 is longest


TINY_TRAIN = ["--set=num_envs=2", "--set=rollout_steps=10", "--set=chunk_length=5", "--set=hidden=16",
              "--set=ppo_epochs=1", "--set=num_minibatches=2", "--set=train.eval_envs=2", "--set=train.eval_every=0.5", "--set=train.eval_min_steps=0",
              "--set=train.torch_threads=1", "--set=precision=fp32"]


def test_tune_searches_the_arms_own_space_resumably_and_refuses_an_arm_without_one(tmp_path, capsys):
    """`fleetbench tune`: TPE over the config's tuning_space, the same objective for every arm; a
    rerun trains nothing more; MAPPO (no parameter of its own) and a bad --space are one-line errors."""
    runs = tmp_path / "tune"
    argv = ["tune", "--algo", "mappo-lag", "--scenario", "navigation-n4", "--trials", "2", "--steps", "40",
            "--runs", str(runs), *TINY_TRAIN]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["trials"] == 2 and set(res["best_params"]) == {"lambda_gain", "lambda_init"}
    saved = json.loads((runs / "tuning.json").read_text())
    assert saved["seed"] == 1000 and len(saved["all"]) == 2 and saved["space"]["lambda_gain"] == [0.05, 10.0, "log"]
    assert all(0.05 <= t["params"]["lambda_gain"] <= 10.0 for t in saved["all"])
    assert saved["objective_name"] == "constrained"
    assert saved["versions"] == {"algorithm_revision": MAPPOLag.revision}  # what tuned_from checks
    assert (runs / "figures" / "tuning_sensitivity.png").is_file()
    # the confirmation: the two best trials and the untuned setting on seeds 1001-1002, best mean wins
    conf = saved["confirmation"]
    assert conf["seeds"] == [1001, 1002] and [c["candidate"] for c in conf["candidates"]][0] == "default"
    assert conf["candidates"][0]["params"] == {"lambda_gain": MAPPOLagConfig.lambda_gain, "lambda_init": MAPPOLagConfig.lambda_init}
    assert {c["candidate"] for c in conf["candidates"][1:]} == {f"trial_{t['slot']:03d}" for t in saved["all"]}
    for c in conf["candidates"]:
        for s, v in c["scores"].items():  # each score is the objective of that run's own log
            evs = [r for r in RunDir(runs / "confirm" / c["candidate"] / f"seed{s}").read_log() if r["kind"] == "eval"][-3:]
            gc, dep = (sum(e[k] for e in evs) / len(evs) for k in ("goal_completion", "depletion_rate"))
            assert v == pytest.approx(gc if dep <= 0.02 else -dep)  # the constrained objective (lexicographic)
        assert c["mean"] == pytest.approx(sum(c["scores"].values()) / 2)
    assert conf["winner"] == max(conf["candidates"], key=lambda c: c["mean"])["candidate"] == res["winner"]
    stamp = {p: p.stat().st_mtime_ns for p in runs.glob("**/metrics.jsonl")}
    assert len(stamp) == 8
    assert main(argv) == 0 and json.loads(capsys.readouterr().out)["trials"] == 2
    assert {p: p.stat().st_mtime_ns for p in runs.glob("**/metrics.jsonl")} == stamp  # nothing retrained
    for bad, needle in ((["--algo", "mappo"], "mappo has no tuning_space"),
                        (["--algo", "mappo-lag", "--space", "lambda_lr=0.5"], "is not KEY=LOW:HIGH"),
                        (["--algo", "mappo-lag", "--space", "lambda_lr=0:1:log"], "space.lambda_lr"),
                        (["--algo", "mappo-lag", "--objective", "nope"], "--objective: invalid choice")):
        p = subprocess.run([sys.executable, "-m", "fleetbench", "tune", *bad, "--steps", "40", "--runs",
                            str(tmp_path / "bad"), *TINY_TRAIN], capture_output=True, text=True)
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and needle in p.stderr, p.stderr


def test_the_a2_studys_signature_is_unchanged_so_its_journals_still_match():
    import hashlib

    from fleetbench.bench.studies import OBJECTIVE, SPACE, objective_signature

    old = hashlib.sha256(json.dumps({"objective": OBJECTIVE, "space": SPACE, "scenario": "navigation-n7", "steps": 5,
                                     "overrides": {"a": "1"}}, sort_keys=True).encode()).hexdigest()[:16]
    assert objective_signature("navigation-n7", 5, {"a": "1"}) == old


def test_every_tuning_space_names_real_fields_with_valid_ranges():
    import dataclasses

    from fleetbench import scenarios
    from fleetbench.algorithms import algorithm_entry, algorithm_names

    env_fields = {f.name for f in dataclasses.fields(scenarios.scenario_config("navigation-n7"))}
    for name in algorithm_names():
        cfg_cls = algorithm_entry(name)[1]
        fields = {f.name for f in dataclasses.fields(cfg_cls)}
        for key, (lo, hi, scale) in cfg_cls.tuning_space.items():
            assert (key.removeprefix("env.") in env_fields) if key.startswith("env.") else key in fields, (name, key)
            assert lo < hi and scale in ("linear", "log") and (scale == "linear" or lo > 0), (name, key)
            default = getattr(cfg_cls(), key, None)
            assert default is None or lo <= default <= hi, (name, key, default)  # the paper's value is inside


# --- configs as files, runs as starting points (issue 41, item 4) -----------------------------------

TINY = ["--set", "num_envs=2", "--set", "rollout_steps=10", "--set", "chunk_length=5", "--set", "hidden=16",
        "--set", "num_minibatches=2", "--set", "train.eval_envs=2", "--set", "ppo_epochs=1", "--quiet"]


def _config(run) -> dict:
    return json.loads((run / "config.json").read_text())


def test_a_config_file_sets_what_set_does_and_set_overrides_it(tmp_path, capsys):
    toml = tmp_path / "exp.toml"
    toml.write_text('lr = 0.001\nhidden = 16\n[train]\neval_envs = 3\n[env]\nhorizon = 50\n')
    args = ["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "20", "--config", str(toml), *TINY]
    assert main([*args, "--out", str(tmp_path / "a"), "--set", "lr=0.005"]) == 0
    cfg = _config(tmp_path / "a")  # the file's lr and eval_envs (3), each overridden by --set (TINY's is 2)
    assert cfg["algo_config"]["lr"] == 0.005 and cfg["trainer_config"]["eval_envs"] == 2
    assert cfg["env_overrides"]["horizon"] == 50
    summary = json.loads(capsys.readouterr().out)
    assert summary["precision"] in ("fp32", "bf16") and summary["torch_threads"] >= 1  # what auto resolved to
    (tmp_path / "bad.toml").write_text("[algo]\nlr = 1\n")
    assert main(["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "20",
                 "--config", str(tmp_path / "bad.toml")]) == 2
    assert "table [algo]" in capsys.readouterr().err


def test_train_from_a_run_reuses_its_config_and_set_changes_it(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["train", "--algo", "mappo", "--scenario", "navigation-n4", "--seed", "3", "--steps", "20",
                 "--out", str(a), "--set", "lr=0.004", *TINY]) == 0
    assert main(["train", "--from", str(a), "--steps", "20", "--out", str(b), "--set", "gamma=0.9", "--quiet"]) == 0
    ca, cb = _config(a), _config(b)
    assert (cb["algo"], cb["scenario"], cb["seed"]) == ("mappo", "navigation-n4", 3)
    changed = {k for k in ca["algo_config"] if ca["algo_config"][k] != cb["algo_config"][k]}
    assert changed == {"gamma"} and cb["trainer_config"] == ca["trainer_config"]
    capsys.readouterr()
    assert main(["train", "--from", str(a), "--steps", "20", "--quiet"]) == 2  # never into the run itself by default
    assert "out: required with --from" in capsys.readouterr().err


def test_the_mismatch_error_names_the_fields_that_differ_and_unknown_keys_get_a_suggestion(tmp_path, capsys):
    out = tmp_path / "r"
    base = ["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "20", "--out", str(out), *TINY]
    assert main(base) == 0
    capsys.readouterr()
    assert main([*base, "--set", "gamma=0.9"]) == 2
    err = capsys.readouterr().err
    assert "algo_config.gamma: 0.99 -> 0.9" in err and err.count("\n") == 1
    assert main(["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "20", "--set", "gama=0.9"]) == 2
    assert "did you mean 'gamma'?" in capsys.readouterr().err


def test_figures_for_a_users_runs_never_mix_in_the_committed_deployment(tmp_path, capsys):
    run = tmp_path / "mine" / "mappo" / "navigation-n4" / "seed0"
    assert main(["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "20", "--out", str(run), *TINY]) == 0
    capsys.readouterr()
    assert main(["figures", "--runs", str(tmp_path / "mine")]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["deploy"] is None and not list((tmp_path / "mine" / "figures").glob("*deploy*"))


def test_a_requested_logger_that_is_not_installed_is_an_error_never_silence(tmp_path, capsys):
    import importlib.util

    args = ["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "20", "--out", str(tmp_path / "r"),
            "--set", "train.tensorboard=true", *TINY]
    if importlib.util.find_spec("tensorboard") is None:
        assert main(args) == 2
        assert "train.tensorboard: true, but tensorboard is not installed" in capsys.readouterr().err
        assert not (tmp_path / "r").exists()
    else:
        assert main(args) == 0 and any((tmp_path / "r" / "tensorboard").iterdir())
