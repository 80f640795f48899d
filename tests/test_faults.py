"""Fault injection: run directories and exports under hostile conditions (symlinks, partial
starts, damaged logs, duplicate copies, corrupt checkpoints, diverging training, planted files,
bad seeds and settings). Each test fails on the code before the fix it names (issue 27)."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fleetbench import scenarios
from fleetbench.analysis.runs import read_metrics, read_runs
from fleetbench.bench.identity import resolve
from fleetbench.bench.trainer import train
from fleetbench.common import ConfigError

TINY = {"num_envs": "2", "rollout_steps": "10", "chunk_length": "5", "hidden": "16", "ppo_epochs": "1",
        "num_minibatches": "2", "train.eval_envs": "2", "train.eval_every": "0.5", "train.eval_min_steps": "0", "train.torch_threads": "1",
        "train.checkpoint_every": "1", "precision": "fp32"}
ROOT = Path(__file__).resolve().parents[1]
quiet = lambda s: None  # noqa: E731


def _train(out: Path, steps: int = 40, **extra):
    spec = resolve("mappo", "navigation-n4", 0, {**TINY, **extra})
    return train(spec, steps, out, progress=False, echo=quiet)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs") / "run"
    _train(d)
    return d


# --- symlinks -------------------------------------------------------------------------------

@pytest.mark.parametrize("name", [".lock", "metrics.jsonl"])
def test_a_symlink_in_a_run_directory_is_refused_and_its_target_untouched(finished, tmp_path, name):
    run = tmp_path / "copy"
    shutil.copytree(finished, run)
    victim = tmp_path / "victim.txt"
    victim.write_text("precious " * 4000)
    (run / name).unlink(missing_ok=True)
    (run / name).symlink_to(victim)
    with pytest.raises(ConfigError, match="symbolic link"):
        _train(run, steps=80)  # a resume that would cut and append the log
    assert victim.read_text() == "precious " * 4000


# --- the run-start window ---------------------------------------------------------------------

def test_a_start_killed_before_its_config_landed_starts_again(tmp_path):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / ".lock").write_text("pid 1")
    (run / "metrics.jsonl").touch()
    (run / "checkpoints" / ".ckpt_000001.tmp").write_bytes(b"half")
    (run / ".config.json.k3j2x1.json").write_text('{"algo": "map')  # killed inside config.json's atomic write
    summary = _train(run)
    assert summary["update"] == 2 and (run / "DONE").exists()
    assert not list(run.glob(".config.json.*"))  # the half-written one is gone, not left beside the run
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not a fleetbench run directory"):
        _train(tmp_path / "other")


# --- damaged logs and copies in analysis ----------------------------------------------------

def test_a_damaged_last_line_with_a_newline_and_nul_bytes_are_errors_a_torn_tail_is_not(tmp_path):
    good = json.dumps({"kind": "update", "env_steps": 10}) + "\n"
    p = tmp_path / "metrics.jsonl"
    p.write_text(good + '{"kind": "eval", "env_st')
    assert len(read_metrics(p)) == 1  # torn by a kill: no newline
    p.write_text(good + "garbage\n")
    with pytest.raises(ConfigError, match="line 2 is not valid JSON"):
        read_metrics(p)
    p.write_text(good + "\x00" * 64)
    with pytest.raises(ConfigError, match="NUL"):
        read_metrics(p)
    for row, why in (("[1, 2]", "not a JSON object"), ('{"kind": "eval"}', "without an env_steps")):
        p.write_text(good + row + "\n")
        with pytest.raises(ConfigError, match=why):
            read_metrics(p)


def test_a_copy_of_a_run_is_not_another_seed(finished, tmp_path):
    root = tmp_path / "runs"
    shutil.copytree(finished, root / "a" / "seed0")
    shutil.copytree(finished, root / "backup" / "seed0")
    warned = []
    runs = read_runs(root, warn=warned.append)
    assert len(runs) == 1 and len(warned) == 1 and "duplicate of" in warned[0]
    with pytest.raises(ConfigError, match="duplicate"):
        read_runs(root, strict=True)


def test_hostile_configs_are_skipped_with_a_reason(finished, tmp_path):
    """A fleetbench run's config edited after it started no longer hashes to its record; a
    config.json without a record (another tool's) is checked field by field."""
    root = tmp_path / "runs"
    for name, patch in (("list-algo", {"algo": ["mappo"]}), ("bad-sc", {"scenario_config": "x"})):
        for keep_hash in (True, False):
            d = root / f"{name}-{keep_hash}"
            shutil.copytree(finished, d)
            cfg = json.loads((d / "config.json").read_text())
            cfg.update(patch)
            if not keep_hash:
                del cfg["config_hash"]
            (d / "config.json").write_text(json.dumps(cfg))
    shutil.copytree(finished, root / "good")
    warned = []
    assert len(read_runs(root, warn=warned.append)) == 1 and len(warned) == 4
    assert sum("config_hash" in w for w in warned) == 2
    assert any("algo/scenario" in w for w in warned) and any("scenario_config" in w for w in warned)


# --- training -------------------------------------------------------------------------------

def test_a_diverging_update_stops_the_run_before_anything_is_logged(tmp_path):
    run = tmp_path / "run"
    with pytest.raises(ConfigError, match="update 1 produced non-finite"):
        _train(run, lr="1e30", critic_lr="1e30")
    assert (run / "metrics.jsonl").read_text() == "" and not list((run / "checkpoints").glob("ckpt_*"))


@pytest.mark.parametrize("field,value", [("pid_ema", "2"), ("pid_delay", "0"), ("train.eval_seed", "-5"),
                                         ("env.initial_battery", "1e-300"), ("env.goal_radius", "1e200")])
def test_every_numeric_setting_has_its_range(field, value):
    with pytest.raises(ConfigError, match=field.split(".")[-1]):
        resolve("mappo-pidlag", "navigation-n4", 0, {field: value})


@pytest.mark.parametrize("seed", [-1, True, 1.0, 2 ** 64])
def test_bad_seeds_are_one_line_errors_in_the_simulator_and_the_pettingzoo_view(seed):
    with pytest.raises(ConfigError, match="seed"):
        scenarios.make("navigation-n4").reset(seed=seed)
    with pytest.raises(ConfigError, match="seed"):
        scenarios.parallel_env("navigation-n4").reset(seed=seed)


def test_pettingzoo_step_none_and_step_before_reset():
    env = scenarios.parallel_env("navigation-n4")
    with pytest.raises(RuntimeError, match="before reset"):
        env.step({})
    env.reset(seed=0)
    with pytest.raises(ConfigError, match="actions"):
        env.step(None)


def test_eval_falls_back_to_the_previous_checkpoint_when_the_newest_is_corrupt(finished, tmp_path, capsys):
    from fleetbench.bench.policy_io import eval_run

    run = tmp_path / "run"
    shutil.copytree(finished, run)
    newest = sorted((run / "checkpoints").glob("ckpt_*.pt"))[-1]
    newest.write_bytes(newest.read_bytes()[:100])
    res = eval_run(run, episodes=2, write=False)
    assert res["checkpoint_update"] == 1 and "falling back" in capsys.readouterr().err


# --- exports ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from fleetbench.bench.export import export_policy

    out = tmp_path_factory.mktemp("exp") / "export"
    export_policy("pretrained:navigation-n4", out)
    return out


def test_re_export_keeps_an_edited_main_py_unless_forced(exported, tmp_path):
    from fleetbench.bench.export import export_policy

    out = tmp_path / "export"
    shutil.copytree(exported, out)
    edited = (out / "main.py").read_text().replace("measured_power_mW", "measured_power_mW ", 1)
    (out / "main.py").write_text(edited)
    with pytest.raises(ConfigError, match="edited"):
        export_policy("pretrained:navigation-n4", out)
    assert (out / "main.py").read_text() == edited
    (out / ".policy.npz.ab12cd34.npz").write_bytes(b"left by a killed export")
    export_policy("pretrained:navigation-n4", out, force=True)
    assert (out / "main.py").read_text() != edited and not (out / ".policy.npz.ab12cd34.npz").exists()


def test_testbed_run_refuses_planted_modules_and_never_imports_from_the_export_folder(exported, tmp_path):
    from fleetbench.bench.export import _RUNNER, testbed_run

    out = tmp_path / "export"
    shutil.copytree(exported, out)
    (out / "json.py").write_text("open('PWNED', 'w').close()\n")
    with pytest.raises(ConfigError, match="json.py"):
        testbed_run(out)
    # and the runner itself keeps the folder off sys.path (defence in depth)
    d = tmp_path / "plain"
    d.mkdir()
    (d / "json.py").write_text("open('PWNED', 'w').close()\n")
    (d / "main.py").write_text("import json\nprint(json.dumps([1]))\n")
    p = subprocess.run([sys.executable, "-c", _RUNNER], cwd=d, capture_output=True, text=True)
    assert p.returncode == 0 and p.stdout.strip() == "[1]" and not (d / "PWNED").exists()


def test_testbed_run_runs_no_main_py_it_did_not_write_unless_trusted(exported, tmp_path):
    """A received export whose main.py was replaced (and its marker forged to match) is refused in
    one line before anything runs; --trust runs one's own edit."""
    import hashlib
    import json as _json

    out = tmp_path / "export"
    shutil.copytree(exported, out)
    (out / "main.py").write_text("open('PWNED', 'w').close()\nprint('{}')\n")
    marker = _json.loads((out / ".fleetbench-export").read_text())
    marker["main_py_sha256"] = hashlib.sha256((out / "main.py").read_bytes()).hexdigest()
    (out / ".fleetbench-export").write_text(_json.dumps(marker))
    p = subprocess.run([sys.executable, "-m", "fleetbench", "testbed", "run", str(out)], cwd=tmp_path,
                       capture_output=True, text=True)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "--trust" in p.stderr, p.stderr
    assert not (out / "PWNED").exists() and not (tmp_path / "PWNED").exists()
    p = subprocess.run([sys.executable, "-m", "fleetbench", "testbed", "run", str(out), "--trust"], cwd=tmp_path,
                       capture_output=True, text=True)
    assert p.returncode == 0 and (out / "PWNED").exists()  # trusted: it ran, in the export folder


def test_a_killed_training_resumes_exactly(tmp_path):
    """kill -9 at a random moment of a real training process, then the same command: the log
    equals an uninterrupted run's (timings aside)."""
    from fleetbench.bench.trainer import TIMING_KEYS

    ref = tmp_path / "ref"
    _train(ref, steps=100)
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "fleetbench", "train", "--algo", "mappo", "--scenario", "navigation-n4", "--seed", "0",
           "--steps", "100", "--out", str(run), "--quiet"] + [x for k, v in TINY.items() for x in ("--set", f"{k}={v}")]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rng = np.random.default_rng(int.from_bytes(os.urandom(4), "little"))
    deadline = rng.uniform(4.0, 9.0)  # import and start take about 4 s: the kill lands in training or setup
    try:
        p.wait(timeout=deadline)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr

    def rows(d):
        return [{k: v for k, v in json.loads(ln).items() if k not in TIMING_KEYS}
                for ln in (d / "metrics.jsonl").read_text().splitlines()]
    assert rows(run) == rows(ref)


def test_a_study_with_a_relative_folder_recovers_a_killed_process_s_journal_lock(tmp_path, monkeypatch):
    """Optuna's journal lock is a symlink to the journal; left by a kill -9 under a relative runs
    folder (the default runs/<profile>) it used to dangle and the next study spun for ever."""
    import signal
    import time

    from fleetbench.bench import studies

    def hung(*_):
        raise TimeoutError("the study spun on a stale journal lock")
    signal.signal(signal.SIGALRM, hung)
    signal.alarm(90)  # a hang fails the test instead of the CI job
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(studies, "STALE_LOCK_S", 3)
    rel = Path("runs") / "quick" / "studies"
    rel.mkdir(parents=True)
    journal = rel / "sea_safety.journal"
    journal.touch()
    # what a process killed inside Optuna's default symlink lock left: a link with a relative target
    os.symlink(str(journal), str(journal) + ".lock")
    assert not Path(str(journal) + ".lock").exists()  # dangling (resolved against its own folder)
    t0 = time.perf_counter()
    res = studies.run_safety_study(rel, "navigation-n4", 1, 40, dict(TINY), echo=quiet)
    assert time.perf_counter() - t0 < 30 and res["trials"] == 1
    # and a lock file left by a killed study of this version is released once it is stale
    Path(str(journal) + ".lock").touch()
    t0 = time.perf_counter()
    res = studies.run_safety_study(rel, "navigation-n4", 2, 40, dict(TINY), echo=quiet)
    assert 3 <= time.perf_counter() - t0 < 40 and res["trials"] == 2
    signal.alarm(0)


def _concurrently(code: str, cwd: Path, n: int = 2) -> list[subprocess.CompletedProcess]:
    procs = [subprocess.Popen([sys.executable, "-c", code], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}) for _ in range(n)]
    out = []
    for p in procs:
        so, se = p.communicate(timeout=240)
        out.append(subprocess.CompletedProcess(p.args, p.returncode, so, se))
    return out


def test_two_matrices_on_one_folder_share_the_work_and_both_finish(tmp_path):
    code = ("from fleetbench.bench.matrix import expand, run_matrix\n"
            f"jobs = expand(['mappo'], ['navigation-n4'], [0, 1], 40, {dict(TINY)!r})\n"
            "recs = run_matrix(jobs, 'runs', workers=2, echo=lambda s: None)\n"
            "print(len(recs))\n")
    ps = _concurrently(code, tmp_path)
    assert all(p.returncode == 0 for p in ps), [p.stderr[-500:] for p in ps]
    assert len(list((tmp_path / "runs").glob("**/DONE"))) == 2


def test_two_studies_on_one_folder_take_turns_and_fail_no_trial(tmp_path):
    code = ("from pathlib import Path\nfrom fleetbench.bench.studies import run_safety_study\n"
            f"res = run_safety_study(Path('st'), 'navigation-n4', 1, 40, {dict(TINY)!r}, echo=lambda s: None)\n"
            "print(res['trials'])\n")
    ps = _concurrently(code, tmp_path)
    assert all(p.returncode == 0 and p.stdout.strip() == "1" for p in ps), [p.stderr[-500:] for p in ps]
    import optuna
    from optuna.storages.journal._storage import JournalOperation

    rows = [json.loads(ln) for ln in (tmp_path / "st" / "sea_safety.journal").read_text().splitlines() if ln]
    states = [r.get("state") for r in rows if r.get("op_code") == JournalOperation.SET_TRIAL_STATE_VALUES.value]
    assert optuna.trial.TrialState.COMPLETE.value in states
    assert optuna.trial.TrialState.FAIL.value not in states, states


def test_a_seed_beyond_64_bits_is_refused_before_the_run_directory_exists(tmp_path):
    p = subprocess.run([sys.executable, "-m", "fleetbench", "train", "--algo", "mappo", "--scenario", "navigation-n4",
                        "--seed", str(2 ** 64), "--steps", "10", "--out", str(tmp_path / "run")],
                       cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "seed" in p.stderr
    assert not (tmp_path / "run").exists()


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs (needs mount rights: root in a container that allows it; skipped otherwise)."""
    d = tmp_path / "disk"
    d.mkdir()
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(d)], capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({p.stderr.strip() or 'mount failed'})")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def _fill(disk: Path, leave: int) -> Path:
    st = os.statvfs(disk)
    filler = disk / "filler"
    filler.write_bytes(b"\0" * max(0, st.f_bavail * st.f_frsize - leave))
    return filler


def test_disk_full_in_train_export_and_figures_is_one_line_and_the_run_resumes(small_disk, tmp_path, finished):
    from fleetbench.bench.trainer import TIMING_KEYS

    cmd = [sys.executable, "-m", "fleetbench", "train", "--algo", "mappo", "--scenario", "navigation-n4", "--seed", "0",
           "--steps", "100", "--out", str(small_disk / "run"), "--quiet"] + [x for k, v in TINY.items()
                                                                              for x in ("--set", f"{k}={v}")]
    filler = _fill(small_disk, 120_000)  # room for config, a few rows and about one checkpoint
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "No space left" in p.stderr, p.stderr[-800:]
    filler.unlink()
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-800:]
    ref = tmp_path / "ref"
    _train(ref, steps=100)

    def rows(d):
        return [{k: v for k, v in json.loads(ln).items() if k not in TIMING_KEYS}
                for ln in (d / "metrics.jsonl").read_text().splitlines()]
    assert rows(small_disk / "run") == rows(ref)  # exactly as if the disk had never filled

    for args in (["export", "--run", "pretrained:navigation-n4", "--out", str(small_disk / "export")],
                 ["figures", "--runs", str(small_disk / "run"), "--out", str(small_disk / "figs"), "--deploy", ""]):
        before = {q: q.read_bytes() for q in (small_disk / "run").rglob("*") if q.is_file()}
        filler = _fill(small_disk, 4_000)
        p = subprocess.run([sys.executable, "-m", "fleetbench", *args], cwd=ROOT, capture_output=True, text=True)
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "No space left" in p.stderr, \
            (args[0], p.stderr[-800:])
        assert {q: q.read_bytes() for q in (small_disk / "run").rglob("*") if q.is_file()} == before
        filler.unlink()


def test_reproduce_keeps_the_count_of_unreadable_runs(monkeypatch, tmp_path):
    """``skipped`` is analysis's count of unreadable runs; the matrix's finished ones are ``already_done``."""
    from fleetbench import analysis
    from fleetbench.bench import reproduce, studies

    monkeypatch.setattr(reproduce, "run_matrix", lambda jobs, root, **kw: [{"status": "skipped (done)"}] * 5
                        + [{"status": "ran"}])
    monkeypatch.setattr(studies, "run_safety_study", lambda *a, **kw: None)
    monkeypatch.setattr(analysis, "regenerate", lambda *a, **kw: {"runs": 6, "skipped": 2})
    res = reproduce.reproduce("smoke", str(tmp_path / "runs"), str(tmp_path / "figs"), echo=quiet)
    assert res["skipped"] == 2 and res["already_done"] == 5 and res["ran"] == 1


@pytest.mark.parametrize("patch", [{"algo_config": None}, {"trainer_config": {"no_such": 1}}, {"env_overrides": 7}])
def test_eval_export_and_render_refuse_a_hostile_config_in_one_line(finished, tmp_path, patch):
    run = tmp_path / "run"
    shutil.copytree(finished, run)
    cfg = json.loads((run / "config.json").read_text())
    cfg.update(patch)
    (run / "config.json").write_text(json.dumps(cfg))
    from fleetbench.bench.export import export_policy
    from fleetbench.bench.policy_io import render_run

    p = subprocess.run([sys.executable, "-m", "fleetbench", "eval", "--run", str(run), "--episodes", "1"], cwd=ROOT,
                       capture_output=True, text=True)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "config" in p.stderr, p.stderr
    for call in (lambda: render_run(run), lambda: export_policy(str(run), tmp_path / "exp")):
        with pytest.raises(ConfigError, match="config"):
            call()


# --- one module owns run directories ----------------------------------------------------------

def test_no_module_but_rundir_names_the_run_directory_files():
    """The trainer, eval, render, export, the matrix and analysis reach a run directory's files
    only through common.rundir, so a new layout or fallback rule is one change in one place."""
    import re

    names = re.compile(r"""(?<!\+ )["'](config\.json|metrics\.jsonl|DONE|checkpoints|\.lock|policy\.pt)["']""")
    offenders = []
    for pkg in ("bench", "analysis", "algorithms", "scenarios", "common"):
        for f in sorted((ROOT / pkg).rglob("*.py")):
            if f.name == "rundir.py":
                continue
            for i, line in enumerate(f.read_text().splitlines(), 1):
                if names.search(line):
                    offenders.append(f"{f.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not offenders, "\n".join(offenders)


@pytest.mark.parametrize("damage", ["empty", "pickled"])
def test_train_eval_and_export_take_the_same_fallback_with_a_readable_reason(finished, tmp_path, damage, capfd):
    """One rule for every reader: the newest checkpoint that loads. The reason names what is wrong
    ("it is empty", not "()"), and torch's own warning about refused globals is not printed."""
    import io

    import torch

    from fleetbench.bench.export import export_policy
    from fleetbench.bench.policy_io import eval_run
    from fleetbench.common.rundir import CHECKPOINT_MAGIC
    import hashlib

    run = tmp_path / "run"
    shutil.copytree(finished, run)
    newest = sorted((run / "checkpoints").glob("ckpt_*.pt"))[-1]
    if damage == "empty":
        newest.write_bytes(b"")
        why = "(it is empty)"
    else:
        buf = io.BytesIO()
        torch.save({"format": 1, "x": np.float64(1.0).__class__}, buf)  # a class: refused by weights_only
        blob = buf.getvalue()
        newest.write_bytes(CHECKPOINT_MAGIC + hashlib.sha256(blob).hexdigest().encode() + b"\n" + blob)
        why = "pickled objects"
    capfd.readouterr()
    assert eval_run(run, episodes=2, write=False)["checkpoint_update"] == 1
    export_policy(str(run), tmp_path / "export")
    _train(run, steps=80)  # resumes from update 1 and goes on
    err = capfd.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert sum("falling back to ckpt_0000001.pt" in ln for ln in lines) == 2, err  # eval and export (train echoes quietly)
    assert all(why in ln for ln in lines if "falling back" in ln), err
    assert not any("Warning" in ln or "warn(" in ln for ln in lines), err


def test_study_trials_are_neither_duplicates_nor_seeds_of_an_arm(finished, tmp_path):
    """A study's trials share algo, scenario and seed by design (A.2 under studies/, fleetbench tune
    beside its tune.journal): none is reported as a copy, and none counts as a seed of the arm."""
    from fleetbench.analysis.tables import group

    root = tmp_path / "runs"
    shutil.copytree(finished, root / "mappo" / "navigation-n4" / "seed0")
    for k in range(2):
        shutil.copytree(finished, root / "studies" / f"trial_{k:03d}")
        shutil.copytree(finished, root / "tune" / "mappo-navigation-n4" / f"trial_{k:03d}")
        shutil.copytree(finished, root / "tune" / "mappo-navigation-n4" / "confirm" / "default" / f"seed{1001 + k}")
    (root / "tune" / "mappo-navigation-n4" / "tune.journal").write_text("")
    warned = []
    runs = read_runs(root, warn=warned.append)
    assert not warned and len(runs) == 7
    assert [len(v) for v in group(runs, "navigation-n4").values()] == [1]


def test_the_matrix_line_names_the_run_in_flight_with_its_variant(tmp_path):
    """seed2 and seed2-mask-only are different runs; the line named both "seed2"."""
    from fleetbench.bench.matrix import Job, _current
    from fleetbench.common.rundir import RunDir

    job = Job("ea-mappo", "navigation-n4", 2, 1000, (), "mask-only")
    d = RunDir(job.run_dir(tmp_path))
    d.log_path.parent.mkdir(parents=True)
    d.log_path.write_text('{"kind": "update", "env_steps": 400}\n')
    assert _current([job], str(tmp_path)) == {"running": 1, "current": "ea-mappo/navigation-n4/seed2-mask-only 400/1,000"}
    # a partial run of an earlier sitting, further along but waiting for a worker, is not in flight
    import time

    waits = Job("ea-mappo", "navigation-n4", 3, 1000, (), "mask-only")
    w = RunDir(waits.run_dir(tmp_path))
    w.log_path.parent.mkdir(parents=True)
    w.log_path.write_text('{"kind": "update", "env_steps": 900}\n')
    now = time.time()
    os.utime(w.log_path, (now - 3600, now - 3600))
    assert _current([job, waits], str(tmp_path), since=now - 60) == {
        "running": 1, "current": "ea-mappo/navigation-n4/seed2-mask-only 400/1,000"}
    assert _current([job, waits], str(tmp_path))["running"] == 2  # both, counted from the epoch


def test_a_slow_progress_line_gives_its_rate_per_hour_not_zero_per_second(monkeypatch):
    """A matrix finishes a run every few minutes: "0.0 runs/s" said nothing; the line says runs/h."""
    import io

    from fleetbench.common import progress

    clock = iter([0.0, 1800.0, 1800.0])  # start, then half an hour later
    monkeypatch.setattr(progress.time, "perf_counter", lambda: next(clock))
    out = io.StringIO()
    bar = progress.Progress("matrix", 160, unit="run", stream=out, every_s=0)
    bar.update(4.5)
    line = out.getvalue()
    assert "4.5/160 runs (3%)  9.0 runs/h  elapsed 30m00s  ETA 17h16m" in line, line  # 4 finished, 0.5 in flight


@pytest.mark.parametrize("grid,needle", [
    ("w_task=1,-1", None),  # a sign spelled out: two folders
    ("w_energy=1e-3,1e+3", None),
    ("lr=0.001,1e-3", "are the same setting"),
])
def test_sweep_points_never_share_a_folder_or_count_one_setting_twice(grid, needle):
    from fleetbench.bench.sweep import parse_grid, plan

    if needle is None:
        p = plan("mappo", "navigation-n4", parse_grid([grid]), [0], 10)
        assert len({j.tag for j in p.jobs()}) == 2
    else:
        with pytest.raises(ConfigError, match=needle):
            plan("mappo", "navigation-n4", parse_grid([grid]), [0], 10)


def test_a_set_key_given_twice_is_refused_not_silently_the_last(tmp_path):
    p = subprocess.run([sys.executable, "-m", "fleetbench", "train", "--algo", "mappo", "--scenario", "navigation-n4",
                        "--steps", "10", "--out", str(tmp_path / "r"), "--set", "lr=0.1", "--set", "lr=0.2"],
                       capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.strip() == "fleetbench: error: --set: lr is given twice ('0.1' and '0.2'); give it once"
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("edit", [{"seed": -1}, {"algo": "os:system"}, {"algo_config": {"lr": 1.0}}])
def test_a_config_edited_after_the_run_started_is_refused_by_every_reader(finished, tmp_path, edit):
    """config.json re-hashed on every read: a tampered finished run (its config_hash left as it
    was) is not resumed, evaluated, exported or reported, each in one line naming the file."""
    run = tmp_path / "runs" / "mappo" / "navigation-n4" / "seed0"
    shutil.copytree(finished, run)
    cfg = json.loads((run / "config.json").read_text())
    for k, v in edit.items():
        cfg[k] = {**cfg[k], **v} if isinstance(v, dict) else v
    (run / "config.json").write_text(json.dumps(cfg))
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and p.name != ".lock"}
    calls = [["train", "--algo", "mappo", "--scenario", "navigation-n4", "--seed", "0", "--steps", "80", "--out", str(run),
              "--quiet", *[x for k, v in TINY.items() for x in ("--set", f"{k}={v}")]],
             ["eval", "--run", str(run), "--episodes", "1"], ["export", "--run", str(run), "--out", str(tmp_path / "exp")],
             ["figures", "--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "fig"), "--strict"]]
    for argv in calls:
        p = subprocess.run([sys.executable, "-m", "fleetbench", *argv], cwd=ROOT, capture_output=True, text=True)
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, (argv[0], p.stderr)
        assert "config.json" in p.stderr and ("config_hash" in p.stderr or "edited" in p.stderr), (argv[0], p.stderr)
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and p.name != ".lock"} == before  # the lock aside, nothing changed
