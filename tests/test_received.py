"""Folders received from someone else are data (issue 42): no write leaves the folder the user named
(a link planted anywhere below it is refused before anything is written), no resume past a
tampered config, no traceback from a malformed file, bounded sizes. Each test failed before."""

import json
import os
import shutil
from pathlib import Path

import pytest

from fleetbench.bench.cli import main
from fleetbench.bench.identity import resolve
from fleetbench.bench.trainer import train
from fleetbench.common import ConfigError, atomic_write_text, files

TINY = {"num_envs": "2", "rollout_steps": "10", "chunk_length": "5", "hidden": "16", "ppo_epochs": "1",
        "num_minibatches": "2", "train.eval_envs": "2", "train.eval_every": "0.5", "train.eval_min_steps": "0", "train.torch_threads": "1",
        "train.checkpoint_every": "1", "precision": "fp32"}
SETS = [a for k, v in TINY.items() for a in ("--set", f"{k}={v}")]
quiet = lambda s: None  # noqa: E731


def _train(out: Path, steps: int = 40, **extra):
    return train(resolve("mappo", "navigation-n4", 0, {**TINY, **extra}), steps, out, progress=False, echo=quiet)


@pytest.fixture(scope="module")
def received(tmp_path_factory):
    """A runs folder as someone else would send it: one finished run of the layout figures reads."""
    d = tmp_path_factory.mktemp("made") / "runs"
    _train(d / "mappo" / "navigation-n4" / "seed0")
    return d


def _copy(received: Path, tmp_path: Path) -> Path:
    recv = tmp_path / "recv"
    shutil.copytree(received, recv, symlinks=True)
    return recv


def _victim(tmp_path: Path) -> Path:
    """A folder outside the received one with a file that must survive."""
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "REPORT.md").write_text("my own report")
    return notes


def _untouched(notes: Path) -> None:
    assert sorted(p.name for p in notes.iterdir()) == ["REPORT.md"]
    assert (notes / "REPORT.md").read_text() == "my own report"


def _one_line(capsys, *words) -> str:
    """The error is one line, the last (progress lines may come before it), and names ``words``."""
    err = capsys.readouterr().err
    last = err.rstrip("\n").split("\n")[-1]
    assert err.count("fleetbench: error: ") == 1 and last.startswith("fleetbench: error: "), err
    assert "Traceback" not in err and all(w in last for w in words), err
    return last


# --- item 1: no write through a link below the named folder ------------------------------------

def test_figures_into_a_received_folder_write_nothing_through_a_planted_link(received, tmp_path, capsys):
    recv, notes = _copy(received, tmp_path), _victim(tmp_path)
    (recv / "figures").symlink_to(notes)
    assert main(["figures", "--runs", str(recv)]) == 2
    _one_line(capsys, "symbolic link", str(recv / "figures"))
    _untouched(notes)


def test_a_link_the_user_names_is_the_users_choice(received, tmp_path):
    """The rule is about links below the named folder: ``--out`` itself may be one (a scratch disk)."""
    recv, elsewhere = _copy(received, tmp_path), tmp_path / "scratch"
    elsewhere.mkdir()
    (tmp_path / "figs").symlink_to(elsewhere)
    assert main(["figures", "--runs", str(recv), "--out", str(tmp_path / "figs")]) == 0
    assert (elsewhere / "REPORT.md").is_file()


@pytest.mark.parametrize("dangling", [False, True])
def test_a_symlinked_run_inside_a_received_sweep_is_not_trained_into(tmp_path, capsys, dangling):
    recv, notes = tmp_path / "recv", _victim(tmp_path)
    run = recv / "mappo" / "navigation-n4" / "seed0-sweep-lr0.001"
    run.parent.mkdir(parents=True)
    run.symlink_to(tmp_path / "nowhere" if dangling else notes)
    args = ["sweep", "--algo", "mappo", "--scenario", "navigation-n4", "--grid", "lr=0.001", "--seeds", "0",
            "--steps", "20", "--runs", str(recv), "--workers", "1", *SETS]
    assert main(args) == 2
    _one_line(capsys, "symbolic link", str(run))
    _untouched(notes)
    assert not (tmp_path / "nowhere").exists()


def test_a_sweeps_figures_folder_may_not_be_a_link(tmp_path, capsys):
    recv, notes = tmp_path / "recv", _victim(tmp_path)
    recv.mkdir()
    (recv / "figures").symlink_to(notes)
    args = ["sweep", "--algo", "mappo", "--scenario", "navigation-n4", "--grid", "lr=0.001", "--seeds", "0",
            "--steps", "20", "--runs", str(recv), "--workers", "1", *SETS]
    assert main(args) == 2
    _one_line(capsys, "symbolic link")
    _untouched(notes)


@pytest.mark.parametrize("planted", ["trial_000", ".study.lock", "tune.journal", "figures"])
def test_a_received_study_folder_keeps_tune_inside_it(tmp_path, capsys, planted):
    recv, notes = tmp_path / "recv", _victim(tmp_path)
    recv.mkdir()
    target = notes if planted in ("trial_000", "figures") else notes / "REPORT.md"
    (recv / planted).symlink_to(target)
    args = ["tune", "--algo", "mappo-lag", "--scenario", "navigation-n4", "--trials", "1", "--steps", "20",
            "--runs", str(recv), "--confirm-seeds", "0", *SETS]
    assert main(args) == 2
    _one_line(capsys, "symbolic link", planted)
    _untouched(notes)


def test_the_walk_refuses_a_link_swapped_in_for_a_folder(tmp_path):
    """The API behind every command: a link at any depth below a root, never followed."""
    notes = _victim(tmp_path)
    (tmp_path / "r" / "a").mkdir(parents=True)
    (tmp_path / "r" / "a" / "b").symlink_to(notes)
    with files.root(tmp_path / "r"):
        for write in (lambda: atomic_write_text(tmp_path / "r/a/b/REPORT.md", "x"),
                      lambda: files.make_dirs(tmp_path / "r/a/b/c"),
                      lambda: files.open_file(tmp_path / "r/a/b/REPORT.md", os.O_WRONLY | os.O_TRUNC),
                      lambda: files.unlink(tmp_path / "r/a/b/REPORT.md"),
                      lambda: files.check(tmp_path / "r/a/b")):
            with pytest.raises(ConfigError, match="symbolic link"):
                write()
        atomic_write_text(tmp_path / "r/a/new/file.txt", "fine")  # folders it makes itself are fine
    _untouched(notes)
    assert (tmp_path / "r/a/new/file.txt").read_text() == "fine"


def test_a_killed_writers_temporary_files_are_removed_by_the_next_regeneration(received, tmp_path):
    recv = _copy(received, tmp_path)
    out = recv / "figures"
    out.mkdir()
    stale, live = out / ".fig2_returns.png.0badcafe.png", out / ".fig3_battery.png.1234abcd.png"
    stale.write_bytes(b"half a png")
    live.write_bytes(b"being written")
    os.utime(stale, (0, 0))
    assert main(["figures", "--runs", str(recv)]) == 0
    assert not stale.exists() and live.exists()  # a live writer's file is seconds old: kept


# --- item 4: every file kind of a real run, mutated: one line or success, never a traceback ----

HOSTILE = [None, -1, 0, "x", "", [], {}, [1, 2], True, 1e308, -1e308, 2**70, 10**40, 0.5, {"a": {"b": []}}]


def _leaves(obj, path=()):
    """Every (path, value) in a JSON-like tree (dicts, lists, arrays as leaves)."""
    if isinstance(obj, dict) and obj:
        for k, v in obj.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(obj, (list, tuple)) and obj and not isinstance(obj, str):
        for i, v in enumerate(obj):
            yield from _leaves(v, path + (i,))
    yield path, obj


def _replace(obj, path, value, delete=False):
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(obj, dict):
        out = dict(obj)
        if delete and not rest:
            out.pop(head, None)
        else:
            out[head] = _replace(obj[head], rest, value, delete)
        return out
    out = list(obj)
    if delete and not rest:
        out.pop(head)
    else:
        out[head] = _replace(obj[head], rest, value, delete)
    return type(obj)(out) if isinstance(obj, tuple) else out


def _mutate_tree(tree, data, arrays: bool = False):
    import numpy as np
    from hypothesis import strategies as st

    leaves = list(_leaves(tree))
    path, old = data.draw(st.sampled_from(leaves), label="where")
    how = data.draw(st.sampled_from(["value", "delete"] + ["array"] * arrays if path else ["value"]), label="how")
    if how == "delete":
        return _replace(tree, path, None, delete=True)
    if how == "array":
        return _replace(tree, path, data.draw(st.sampled_from([np.zeros(3), np.zeros((2, 2), dtype=np.int64), np.full(2, np.nan)])))
    return _replace(tree, path, data.draw(st.sampled_from(HOSTILE), label="value"))


def _mutate_json_text(text: str, data) -> str:
    from hypothesis import strategies as st

    how = data.draw(st.sampled_from(["tree", "truncate", "garbage"]), label="json mutation")
    if how == "truncate":
        return text[: data.draw(st.integers(0, max(0, len(text) - 1)), label="cut")]
    if how == "garbage":
        at = data.draw(st.integers(0, len(text)), label="at")
        return text[:at] + data.draw(st.sampled_from(['{"', "]", "\x00", "NaN", "[" * 5000, "9" * 5000]), label="junk") + text[at:]
    return json.dumps(_mutate_tree(json.loads(text), data))


def _mutate(run: Path, kind: str, data) -> None:
    from hypothesis import strategies as st

    from fleetbench.common.rundir import checkpoint_bytes, read_checkpoint

    if kind == "config":
        p = run / "config.json"
        p.write_text(_mutate_json_text(p.read_text(), data))
    elif kind == "done":
        p = run / "DONE"
        p.write_text(_mutate_json_text(p.read_text(), data))
    elif kind == "log":
        p = run / "metrics.jsonl"
        lines = p.read_text().splitlines()
        i = data.draw(st.integers(0, len(lines) - 1), label="row")
        lines[i] = _mutate_json_text(lines[i], data)
        p.write_text("\n".join(lines) + "\n")
    elif kind == "checkpoint":  # after the checksum: the payload is what someone else chose to write
        p = sorted((run / "checkpoints").glob("ckpt_*.pt"))[-1]
        ck = read_checkpoint(p)
        keep = {k: v for k, v in ck.items() if k != "algo"}  # the weights are torch's to refuse (load_state_dict)
        if data.draw(st.booleans(), label="weights too"):
            keep = ck
        p.write_bytes(checkpoint_bytes({**ck, **_mutate_tree(keep, data, arrays=True)}))
    elif kind == "entry":  # a file where a folder must be, or the other way round
        name = data.draw(st.sampled_from(["DONE", "metrics.jsonl", "checkpoints", "config.json"]), label="entry")
        p = run / name
        shutil.rmtree(p) if p.is_dir() else p.unlink()
        p.write_text("x") if name == "checkpoints" else p.mkdir()


def _tree_digest(d: Path) -> dict:
    import hashlib

    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.rglob("*")) if p.is_file()}


def test_fuzz_every_file_kind_of_a_run_gives_success_or_one_line(received, tmp_path_factory, capsys):
    """Mutations of config.json, DONE, metrics rows, checksummed checkpoint payloads and entry
    kinds, then a resume, an eval or an analysis over the folder: exit 0 or 2, never a traceback,
    nothing outside the temporary folder changed."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    before = _tree_digest(received)
    seen = []

    @settings(max_examples=int(os.environ.get("FLEETBENCH_FUZZ_EXAMPLES", "40")), deadline=None, derandomize="FLEETBENCH_FUZZ_RANDOM" not in os.environ,
              suppress_health_check=list(HealthCheck), database=None)
    @given(kind=st.sampled_from(["config", "done", "log", "checkpoint", "entry"]),
           command=st.sampled_from(["train", "eval", "phases"]), data=st.data())
    def case(kind, command, data):
        recv = tmp_path_factory.mktemp("fuzz") / "recv"
        shutil.copytree(received, recv)
        run = recv / "mappo" / "navigation-n4" / "seed0"
        _mutate(run, kind, data)
        args = {"train": ["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "60", "--out", str(run),
                          *SETS],
                "eval": ["eval", "--run", str(run), "--episodes", "1"],
                "phases": ["phases", "--runs", str(recv)]}[command]
        capsys.readouterr()
        code = main(args)  # an exception here is the traceback a user would see
        err = capsys.readouterr().err
        assert code in (0, 2) and "Traceback" not in err, err
        if code == 2:
            assert err.rstrip("\n").split("\n")[-1].startswith("fleetbench: error: "), err
        seen.append((kind, command, code))

    case()
    assert _tree_digest(received) == before  # the original was never touched
    assert len(seen) >= 10 and {k for k, _, _ in seen} >= {"config", "log", "checkpoint"}


# --- item 4: the probes that printed a traceback, each a one-line error with nothing changed -----

def _run_of(recv: Path) -> Path:
    return recv / "mappo" / "navigation-n4" / "seed0"


def _digest_but_lock(d: Path) -> dict:
    return {k: v for k, v in _tree_digest(d).items() if not k.endswith(".lock")}


def _resume_args(run: Path, steps: int = 60) -> list[str]:
    return ["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", str(steps), "--out", str(run), *SETS]


def _payload(run: Path, **change):
    from fleetbench.common.rundir import checkpoint_bytes, read_checkpoint

    for p in sorted((run / "checkpoints").glob("ckpt_*.pt")):
        ck = read_checkpoint(p)
        for k, v in change.items():
            if v is KeyError:
                ck.pop(k)
            else:
                ck[k] = v
        p.write_bytes(checkpoint_bytes(ck))  # a valid checksum over a payload someone else chose


@pytest.mark.parametrize("change", [{"counters": KeyError}, {"env": KeyError}, {"algo": KeyError},
                                    {"last_eval": "x"}, {"ep_return": "x"}, {"log_offset": -1},
                                    {"counters": {"update": "2"}}, {"env": {}}])
def test_a_checksummed_checkpoint_of_the_wrong_shape_is_one_line_and_keeps_done(received, tmp_path, capsys, change):
    recv = _copy(received, tmp_path)
    run = _run_of(recv)
    _payload(run, **change)
    before = _digest_but_lock(recv)
    assert main(_resume_args(run)) == 2
    _one_line(capsys, "checkpoint")
    assert _digest_but_lock(recv) == before and (run / "DONE").is_file()


@pytest.mark.parametrize("edit", ["environment", "deep", "digits", "algo_config"])
@pytest.mark.parametrize("command", ["train", "eval", "figures"])
def test_a_malformed_config_is_one_line_for_every_reader(received, tmp_path, capsys, edit, command):
    recv = _copy(received, tmp_path)
    run = _run_of(recv)
    p = run / "config.json"
    meta = json.loads(p.read_text())
    text = {"environment": lambda: json.dumps({**meta, "versions": {**meta["versions"], "environment": "two"}}),
            "deep": lambda: p.read_text()[:-2] + ', "x": ' + "[" * 100_000 + "]" * 100_000 + "}",
            "digits": lambda: p.read_text().replace('"seed": 0', '"seed": ' + "9" * 5000),
            "algo_config": lambda: json.dumps({**meta, "algo_config": [1, 2]})}[edit]()
    p.write_text(text)
    before = _digest_but_lock(recv)
    args = {"train": _resume_args(run), "eval": ["eval", "--run", str(run), "--episodes", "1"],
            "figures": ["figures", "--runs", str(recv), "--strict"]}[command]
    assert main(args) == 2
    _one_line(capsys, "config.json")
    assert _digest_but_lock(recv) == before


def test_an_update_row_without_its_counter_is_one_line_in_figures(received, tmp_path, capsys):
    recv = _copy(received, tmp_path)
    log = _run_of(recv) / "metrics.jsonl"
    rows = [json.loads(x) for x in log.read_text().splitlines()]
    rows[-2 if rows[-1]["kind"] == "eval" else -1].pop("cum_depletions")
    log.write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert main(["figures", "--runs", str(recv), "--strict"]) == 2
    _one_line(capsys, "cum_depletions")


@pytest.mark.parametrize("entry", ["DONE", "metrics.jsonl", "checkpoints"])
def test_an_entry_of_the_wrong_kind_is_one_line_for_train(received, tmp_path, capsys, entry):
    recv = _copy(received, tmp_path)
    p = _run_of(recv) / entry
    shutil.rmtree(p) if p.is_dir() else p.unlink()
    p.write_text("x") if entry == "checkpoints" else p.mkdir()
    assert main(_resume_args(_run_of(recv))) == 2
    _one_line(capsys)


def test_eval_json_as_a_folder_dangling_out_and_phases_into_a_folder(received, tmp_path, capsys):
    recv = _copy(received, tmp_path)
    (_run_of(recv) / "eval.json").mkdir()
    assert main(["eval", "--run", str(_run_of(recv)), "--episodes", "1"]) == 2
    _one_line(capsys, "eval.json")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    assert main(["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "20", "--out",
                 str(tmp_path / "dangling"), *SETS]) == 2
    _one_line(capsys, "does not exist")
    (tmp_path / "table").mkdir()
    assert main(["phases", "--runs", str(recv), "--out", str(tmp_path / "table")]) == 2
    _one_line(capsys, "is a folder")


@pytest.mark.parametrize("journal", ["hello\n", '{"op_code": 99}\n'])
def test_a_damaged_tune_journal_is_one_line(tmp_path, capsys, journal):
    (tmp_path / "study").mkdir()
    (tmp_path / "study" / "tune.journal").write_text(journal)
    args = ["tune", "--algo", "mappo-lag", "--scenario", "navigation-n4", "--trials", "1", "--steps", "20",
            "--runs", str(tmp_path / "study"), "--confirm-seeds", "0", *SETS]
    assert main(args) == 2
    _one_line(capsys, "tune.journal")


@pytest.mark.parametrize("space", ["lr=-inf:inf", "hidden=8:32", "bogus=0:1"])
def test_a_tuning_space_the_arm_cannot_take_is_refused_before_the_study_folder_exists(tmp_path, capsys, space):
    args = ["tune", "--algo", "mappo-lag", "--scenario", "navigation-n4", "--trials", "1", "--steps", "20",
            "--runs", str(tmp_path / "study"), "--space", space, "--confirm-seeds", "0", *SETS]
    assert main(args) == 2
    _one_line(capsys, "space.")
    assert not (tmp_path / "study").exists()


def test_a_killed_pool_worker_is_one_line_naming_its_run_and_the_rerun_resumes(tmp_path, capsys, monkeypatch):
    args = ["sweep", "--algo", "mappo", "--scenario", "navigation-n4", "--grid", "lr=0.001", "--seeds", "0",
            "--steps", "40", "--runs", str(tmp_path / "sw"), "--workers", "1", *SETS]
    monkeypatch.setenv("FLEETBENCH_CRASH_DURING_CHECKPOINT", "2")  # the worker dies as the OOM killer kills
    assert main(args) == 2
    _one_line(capsys, "died", "seed0-sweep-lr0.001")
    monkeypatch.delenv("FLEETBENCH_CRASH_DURING_CHECKPOINT")
    assert main(args) == 0
    assert (tmp_path / "sw" / "mappo" / "navigation-n4" / "seed0-sweep-lr0.001" / "DONE").is_file()


# --- item 5: sizes the machine cannot hold ---------------------------------------------------------

@pytest.mark.parametrize("setting, field", [("num_envs=100000000", "num_envs"), ("train.eval_envs=100000000", "eval_envs"),
                                            ("hidden=10000000", "hidden"), ("rollout_steps=1000000000", "rollout_steps"),
                                            ("env.horizon=1000000000", "horizon"), ("env.substeps=1000000", "substeps")])
def test_sizes_beyond_the_machine_are_one_line_before_anything_is_allocated(tmp_path, capsys, setting, field):
    assert main(["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "100", "--out",
                 str(tmp_path / "r"), "--set", setting]) == 2
    _one_line(capsys, field)
    assert not (tmp_path / "r").exists()


def test_the_memory_estimate_grows_with_every_size():
    """At the paper's config it is under 2 GiB (measured 864 MiB peak RSS; never refused on a
    machine that can train it), and it grows with each size."""
    from fleetbench import scenarios
    from fleetbench.bench.trainer import PROCESS_BYTES, memory_need

    env_spec = scenarios.make("navigation-n14", num_envs=1).spec
    base = memory_need(resolve("sea-mappo", "navigation-n14", 0, {}), env_spec)
    assert PROCESS_BYTES < base < 2 * 2**30
    for k, v in (("num_envs", "32"), ("hidden", "512"), ("rollout_steps", "200")):
        assert memory_need(resolve("sea-mappo", "navigation-n14", 0, {k: v}), env_spec) > base


# --- item 6: the smaller cases ----------------------------------------------------------------------

def test_the_torchrl_view_refuses_one_hot_actions_that_are_not_one_hot():
    import torch

    from fleetbench.scenarios.torchrl_env import FleetTorchRLEnv

    env = FleetTorchRLEnv("navigation-n4", num_envs=2)
    td = env.reset()
    a = env.spec_a = env._env.spec.num_actions
    for bad in (torch.full((2, 4, a), float("nan")), torch.zeros(2, 4, a), -torch.nn.functional.one_hot(
            torch.zeros(2, 4, dtype=torch.long), a).float(), torch.ones(2, 4, a + 1)):
        td["robot", "action"] = bad
        with pytest.raises(ConfigError, match="one-hot"):
            env.step(td)
    with pytest.raises(ConfigError, match="weights.task: must be a finite number"):
        FleetTorchRLEnv("navigation-n4", num_envs=2, weights={"task": float("nan")})


def test_numpy_integers_are_integers_and_a_bare_state_is_one_line():
    import numpy as np

    from fleetbench import scenarios

    assert scenarios.make("navigation-n4", num_agents=np.int64(5)).num_agents == 5
    env = scenarios.make("navigation-n4", num_envs=2)
    env.reset()
    for bad in ({}, {"shape": (2, 4)}, {**env.get_state(), "poses": np.zeros(3)}):
        with pytest.raises(ConfigError, match="env state"):
            env.set_state(bad)


def test_a_shipped_policy_name_never_leaves_the_package(capsys):
    for name in ("pretrained:../../..", "pretrained:../pretrained/navigation-n4", "pretrained:"):
        assert main(["eval", "--run", name, "--episodes", "1"]) == 2
        _one_line(capsys, "no shipped policy")


def test_an_export_whose_config_breaks_a_rule_does_not_run(tmp_path, capsys):
    import numpy as np

    from fleetbench.bench.export import export_policy

    out = tmp_path / "ex"
    export_policy("pretrained:navigation-n4", out)
    z = dict(np.load(out / "policy.npz"))
    cfg = json.loads(str(z["config"]))
    np.savez(out / "policy.npz", **{**z, "config": np.array(json.dumps({**cfg, "horizon": -1}))})
    assert main(["testbed", "run", str(out)]) == 2
    _one_line(capsys, "config.horizon must be an integer >= 1")
