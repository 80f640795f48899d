"""``fleetbench export`` (a policy as a Robotarium testbed submission) and ``fleetbench testbed run``."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from fleetbench.common import ConfigError, atomic_write, atomic_write_text, default_mode

TEMPLATE = Path(__file__).with_name("export_template") / "main.py"
SHIM = Path(__file__).resolve().parents[1] / "scenarios" / "testbed_shim"
REQUIRED = ("main.py", "policy.npz")
#: Marks a folder as a fleetbench export, so a later export may replace its files (and only those).
MARKER = ".fleetbench-export"
OWN_FILES = REQUIRED + (MARKER,)


def _actor_arrays(actor) -> dict[str, np.ndarray]:
    sd = {k: v.detach().double().numpy() for k, v in actor.state_dict().items()}
    return {"inp_w": sd["inp.weight"], "inp_b": sd["inp.bias"], "gru_w_ih": sd["gru.weight_ih_l0"],
            "gru_w_hh": sd["gru.weight_hh_l0"], "gru_b_ih": sd["gru.bias_ih_l0"], "gru_b_hh": sd["gru.bias_hh_l0"],
            "mid_w": sd["mid.weight"], "mid_b": sd["mid.bias"], "out_w": sd["out.weight"], "out_b": sd["out.bias"]}


def _sha(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


#: Temporary files of our own atomic writes (``.NAME.XXXXXXXX.SUFFIX``): a killed export leaves them.
_OUR_TEMP = re.compile(r"\.(main\.py|policy\.npz|\.fleetbench-export)\.[A-Za-z0-9_]{6,}(\.py|\.npz)?")


def export_policy(run: str, out: str | Path, scenario: str | None = None, force: bool = False) -> dict:
    from fleetbench.scenarios.energy.battery import reserve_table
    from fleetbench.scenarios.energy.predictor import SHIPPED_WEIGHTS, load_numpy_predictor, read_npz
    from fleetbench import scenarios
    from .policy_io import load_policy

    spec, algo, ck = load_policy(run)
    if scenario is not None:
        want = scenarios.scenario_config(scenario).num_agents
        have = scenarios.scenario_config(spec.scenario, **spec.env_overrides).num_agents
        if want != have:
            raise ConfigError(f"scenario: the run was trained on {spec.scenario} (N = {have}), "
                              f"not {scenario} (N = {want})")
    env = scenarios.make(spec.scenario, num_envs=1, seed=0, **spec.env_overrides)
    c = env.config
    if c.battery == "off":
        raise ConfigError("run: trained with battery='off'; the export needs the energy model")
    weights_path = c.predictor_weights or SHIPPED_WEIGHTS
    pw = read_npz(weights_path)
    pred = load_numpy_predictor(weights_path)
    off = pred.idle_power() if c.battery_drain == "motion" else 0.0
    reserve = reserve_table(pred, c, off).tolist() if c.mask in ("paper", "invariant") else []
    cfg = {"scenario": spec.scenario, "algo": spec.algo, "env_steps": ck["counters"]["env_steps"],
           "num_agents": c.num_agents, "horizon": c.horizon, "substeps": c.substeps, "goal_radius": c.goal_radius,
           "step_size": c.step_size, "waypoint_inset": c.waypoint_inset, "spawn_half_extent": list(c.spawn_half_extent),
           "min_spacing": c.min_spacing, "initial_battery": c.initial_battery, "capacity_J": c.capacity,
           "energy_cost_multiplier": c.energy_cost_multiplier, "b_crit": c.b_crit, "b_mask": c.b_mask,
           "mask": c.mask, "time_step": env.fleet.c.time_step, "idle_mW": pred.idle_power(),
           "battery_drain": c.battery_drain, "drain_offset_mW": off, "reserve_mWit": reserve, "filter_every": c.filter_every,
           "p_max": pred.p_max, "energy_obs": bool(spec.algo_cfg.energy_obs), "use_mask": bool(spec.algo_cfg.use_mask),
           "projection_distance": env.fleet.c.projection_distance, "safety_radius": env.fleet.c.safety_radius,
           "environment": env.spec.env_version}
    arrays = _actor_arrays(algo.actor)
    for i in range(4):
        arrays[f"pred_w{i}"], arrays[f"pred_b{i}"] = pw[f"w{i}"], pw[f"b{i}"]
    arrays.update(pred_in_mean=pw["in_mean"], pred_in_std=pw["in_std"], pred_out_mean=pw["out_mean"],
                  pred_out_std=pw["out_std"], config=np.array(json.dumps(cfg)))
    out = Path(out)
    fresh = _check_out(out, force)
    marker = json.dumps({"fleetbench_export": 1, "run": str(run), **{k: cfg[k] for k in ("scenario", "algo", "env_steps")},
                         "main_py_sha256": _sha(TEMPLATE)})

    def write_npz(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)

    if fresh:  # a new folder appears whole or not at all
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
        try:
            write_npz(str(tmp / "policy.npz"))
            shutil.copyfile(TEMPLATE, tmp / "main.py")
            (tmp / MARKER).write_text(marker + "\n")
            for f in (tmp, *tmp.iterdir()):
                os.chmod(f, default_mode(f.is_dir()))
            os.replace(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    else:  # an empty folder or a previous export: each of the export's files replaced atomically
        atomic_write(out / "policy.npz", write_npz)
        atomic_write_text(out / "main.py", TEMPLATE.read_text())
        atomic_write_text(out / MARKER, marker + "\n")
    return {"export": str(out), "files": sorted(p.name for p in out.iterdir()), **{k: cfg[k] for k in ("scenario", "algo", "env_steps", "mask")}}


def _check_out(out: Path, force: bool = False) -> bool:
    """Whether ``out`` is new (True) or a folder export may write into (False): an empty folder or a
    previous export (its marker, or exactly main.py + a fleetbench policy.npz) whose main.py is
    the one it wrote (a user's edit, such as measured_power_mW, is kept unless ``force``).
    Anything else is refused before anything is written, so export never deletes or replaces a
    user's file; our own temporary files from a killed export are removed."""
    if not out.exists():
        if out.is_symlink():
            raise ConfigError(f"out: {out} is a dangling symbolic link")
        return True
    if not out.is_dir():
        raise ConfigError(f"out: {out} exists and is not a directory")
    links = sorted(p.name for p in out.iterdir() if p.is_symlink())
    if links:
        raise ConfigError(f"out: {out / links[0]} is a symbolic link; export writes only regular files")
    for p in out.iterdir():
        if _OUR_TEMP.fullmatch(p.name) and p.is_file():
            p.unlink()
    have = {p.name for p in out.iterdir()}
    if not have:
        return False
    foreign = sorted(have - set(OWN_FILES))
    if foreign:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise ConfigError(f"out: {out} holds files that are not a fleetbench export's ({shown}); "
                          "export writes only into a new or empty folder or over a previous export")
    if MARKER not in have and _export_npz_problem(out / "policy.npz"):
        raise ConfigError(f"out: {out} holds main.py/policy.npz that are not a fleetbench export's; "
                          "export writes only into a new or empty folder or over a previous export")
    if "main.py" in have and not force:
        try:
            wrote = json.loads((out / MARKER).read_text()).get("main_py_sha256")
        except (OSError, ValueError, AttributeError):
            wrote = None
        if _sha(out / "main.py") not in {wrote, _sha(TEMPLATE)}:
            raise ConfigError(f"out: {out / 'main.py'} was edited since it was exported; export would replace "
                              "it (keep a copy and pass --force, or export to another folder)")
    return False


#: The export config's fields main.py relies on, each with its rule (checked before it runs).
_EXPORT_RULES = {
    **{k: ("an integer >= 1", lambda v: type(v) is int and 1 <= v <= 10**6)
       for k in ("num_agents", "horizon", "substeps", "filter_every", "environment")},
    **{k: ("a finite number > 0", lambda v: _real(v) and v > 0)
       for k in ("goal_radius", "step_size", "capacity_J", "time_step", "p_max", "safety_radius",
                 "projection_distance", "energy_cost_multiplier")},
    **{k: ("a finite number >= 0", lambda v: _real(v) and v >= 0)
       for k in ("idle_mW", "drain_offset_mW", "waypoint_inset", "min_spacing", "env_steps")},
    **{k: ("a fraction in [0, 1]", lambda v: _real(v) and 0 <= v <= 1) for k in ("initial_battery", "b_crit", "b_mask")},
    **{k: ("text", lambda v: isinstance(v, str)) for k in ("scenario", "algo", "mask", "battery_drain")},
    **{k: ("true or false", lambda v: type(v) is bool) for k in ("energy_obs", "use_mask")},
    "spawn_half_extent": ("two numbers > 0", lambda v: isinstance(v, list) and len(v) == 2 and all(_real(x) and x > 0 for x in v)),
    "reserve_mWit": ("a list of finite numbers", lambda v: isinstance(v, list) and all(_real(x) for x in v)),
}


def _real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)


def _export_npz_problem(path: Path) -> str | None:
    """None if ``path`` is an export's policy.npz (its config by the rules main.py relies on, its
    actor and predictor arrays finite), else why not."""
    try:
        with np.load(path, allow_pickle=False) as z:
            cfg = json.loads(str(z["config"]))
            arrays = {k: z[k] for k in z.files if k != "config"}
    except Exception as exc:  # noqa: BLE001
        return type(exc).__name__
    if not isinstance(cfg, dict):
        return "its config is not a mapping"
    for k, (rule, ok) in _EXPORT_RULES.items():
        if k in cfg and not ok(cfg[k]):
            return f"config.{k} must be {rule}, got {cfg[k]!r}"[:200]
    missing = [k for k in ("inp_w", "pred_w0") if k not in arrays]
    if missing:
        return f"it lacks {', '.join(missing)}"
    bad = sorted(k for k, a in arrays.items() if a.dtype.kind not in "fiub" or (a.dtype.kind == "f" and not np.isfinite(a).all()))
    return f"{bad[0]} is not a finite numeric array" if bad else None


_ERROR_KEYS = (("outside the boundaries", "boundary"), ("robots collided", "collision"),
               ("actuator limits", "actuator"))


def _testbed_report(lines: list[str]) -> dict:
    """What the classic simulator's ``call_at_scripts_end`` printed, parsed: its real-time
    estimate and its error counts (the official rules; 0 where it printed none)."""
    report: dict = {"estimate_s": None, "errors": {key: 0 for _, key in _ERROR_KEYS}}
    for ln in lines:
        m = re.search(r"approximately (\d+) real seconds", ln)
        if m:
            report["estimate_s"] = int(m.group(1))
        m = re.search(r"Simulation had (\d+) (.*)", ln)
        if m:
            for text, key in _ERROR_KEYS:
                if text in m.group(2):
                    report["errors"][key] = int(m.group(1))
    return report


def official_rps_available() -> bool:
    """Whether the official classic simulator (``robotarium-python-simulator``, package ``rps``)
    is importable, not counting fleetbench's own shim."""
    spec = importlib.util.find_spec("rps")
    return spec is not None and spec.origin is not None and SHIM not in Path(spec.origin).resolve().parents


#: How ``testbed run`` starts main.py: isolated, with the export folder off sys.path (what
#: ``python -P`` does, spelled out for Python 3.10), so nothing planted beside main.py can shadow
#: a module it imports.
_RUNNER = ("import runpy, sys; sys.path[:] = [p for p in sys.path if p not in ('', '.')]; "
           "sys.argv = ['main.py']; runpy.run_path('main.py', run_name='__main__')")


def testbed_run(export_dir: str | Path, seed: int = 0, episodes: int = 1, timeout: float = 3600,
                official: bool = False, trust: bool = False) -> dict:
    """Run the unchanged main.py: on fleetbench's simulator through the rps shim, or with
    ``official`` on the installed official classic simulator. Returns the script's JSON line plus
    ``testbed`` (the simulator's own printed estimate and error counts) and ``testbed_output``
    (what it printed).

    An export is code: running it runs its main.py. A main.py that differs from the one this
    fleetbench writes (compared by sha256 with the template itself; the export's own marker can be
    forged along with the file) runs only with ``trust`` (``--trust``), for one's own edits."""
    d = Path(export_dir)
    missing = [f for f in REQUIRED if not (d / f).is_file()]
    if missing:
        raise ConfigError(f"export: {d} lacks {', '.join(missing)} (not a fleetbench export)")
    problem = _export_npz_problem(d / "policy.npz")
    if problem:
        raise ConfigError(f"export: {d / 'policy.npz'} is missing or corrupted ({problem})")
    extra = sorted(p.name for p in d.iterdir() if p.name not in OWN_FILES and p.name != "__pycache__"
                   and not p.name.endswith((".png", ".gif", ".json", ".csv", ".txt", ".log")))
    if extra:  # a module beside main.py could shadow one it imports
        raise ConfigError(f"export: {d} holds files an export does not ({', '.join(extra[:3])}); "
                          "testbed run refuses to run main.py beside them")
    if not trust and _sha(d / "main.py") != _sha(TEMPLATE):
        raise ConfigError(f"export: {d / 'main.py'} differs from the main.py this fleetbench writes (sha256 "
                          f"{_sha(d / 'main.py')[:12]} != {_sha(TEMPLATE)[:12]}); running it runs its code: pass --trust "
                          "to run it anyway (docs/deploy.md)")
    if official and not official_rps_available():
        raise ConfigError("official: the official Robotarium simulator is not installed "
                          "(pip install robotarium-python-simulator==0.0.0 cvxopt, or the [testbed] extra)")
    # the shim's rps imports the installed fleetbench; nothing but it goes on the path (the package's
    # own folder would make its subpackages importable under their bare names)
    path = [os.environ.get("PYTHONPATH", "")] if official else [str(SHIM), os.environ.get("PYTHONPATH", "")]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in path if p), "MPLBACKEND": "Agg",
           "FLEETBENCH_SEED": str(seed), "FLEETBENCH_EPISODES": str(episodes)}
    p = subprocess.run([sys.executable, "-c", _RUNNER], cwd=d, env=env, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise RuntimeError(f"main.py failed (exit {p.returncode}):\n{p.stderr[-2000:]}")
    out = p.stdout.strip().splitlines()
    lines = [ln for ln in out if ln.startswith("{")]
    if not lines:
        raise RuntimeError(f"main.py printed no JSON line:\n{p.stdout[-2000:]}")
    printed = [ln for ln in out if not ln.startswith("{") and ln.strip()]
    return {**json.loads(lines[-1]), "simulator": "official" if official else "shim",
            "testbed": _testbed_report(printed), "testbed_output": printed}
