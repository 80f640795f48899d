"""GTernal power telemetry: a generator of six motion trials from the physical model, and a loader
that reads the same CSV format from real robots.

Format (CSV, one header line, one row per 30 Hz sample):

    t           s      time since the start of the trial, strictly increasing per (robot_id, trial)
    v           m/s    commanded linear velocity
    w           rad/s  commanded angular velocity
    power_mW    mW     INA260 battery-line power
    robot_id    int    which robot
    trial       str    motion pattern name (straight, turns, arcs, stop_and_go, sinusoid, random_walk)
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from fleetbench.common import ConfigError
from .physics import GTERNAL, PowerModel, RobotParams, sample_robot_params

__all__ = ["TRIALS", "TelemetryError", "trial_commands", "generate_telemetry", "write_telemetry", "load_telemetry",
           "COLUMNS"]

TRIALS = ("straight", "turns", "arcs", "stop_and_go", "sinusoid", "random_walk")
COLUMNS = ("t", "v", "w", "power_mW", "robot_id", "trial")
V_MAX, W_MAX = 0.2, 3.6


class TelemetryError(ConfigError):
    """A telemetry file is unusable; the message is one line naming the column and the problem."""


def _segments(rng, n, lo, hi):
    """Piecewise-constant schedule: segment lengths drawn in [lo, hi] seconds -> index of segment per sample."""
    out = np.empty(n, dtype=np.int64)
    i, k = 0, 0
    while i < n:
        length = int(rng.uniform(lo, hi) * 30)
        out[i:i + length] = k
        i += length
        k += 1
    return out, k


def trial_commands(trial: str, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Commanded (v, w) [n] for one robot running motion pattern ``trial`` at 30 Hz."""
    t = np.arange(n) / 30.0
    if trial == "straight":  # forward/backward runs at assorted speeds, with pauses
        seg, k = _segments(rng, n, 1.5, 4.0)
        speed = rng.uniform(0.04, V_MAX, k) * rng.choice([-1, 1], k) * (rng.random(k) > 0.2)
        v, w = speed[seg], np.zeros(n)
    elif trial == "turns":  # turns in place
        seg, k = _segments(rng, n, 1.0, 3.0)
        w = rng.uniform(0.3, 3.0, k) * rng.choice([-1, 1], k) * (rng.random(k) > 0.2)
        v, w = np.zeros(n), w[seg]
    elif trial == "arcs":
        seg, k = _segments(rng, n, 2.0, 5.0)
        v = rng.uniform(0.04, V_MAX, k)[seg]
        w = (rng.uniform(0.2, 2.0, k) * rng.choice([-1, 1], k))[seg]
    elif trial == "stop_and_go":  # hard starts and stops
        seg, k = _segments(rng, n, 0.5, 2.0)
        v = (rng.uniform(0.1, V_MAX, k) * (np.arange(k) % 2))[seg]
        w = np.zeros(n)
    elif trial == "sinusoid":  # smoothly varying speed
        f = rng.uniform(0.1, 0.5)
        v = 0.1 + 0.1 * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
        w = 0.8 * np.sin(2 * np.pi * rng.uniform(0.05, 0.3) * t + rng.uniform(0, 2 * np.pi))
    elif trial == "random_walk":  # piecewise-random commands like a wandering or learning robot
        seg, k = _segments(rng, n, 0.3, 1.5)
        v = rng.uniform(-V_MAX, V_MAX, k)[seg]
        w = rng.uniform(-2.5, 2.5, k)[seg]
    else:
        raise ValueError(f"trial: unknown motion pattern {trial!r}; valid: {', '.join(TRIALS)}")
    # respect the wheel-speed limit like the testbed does
    r, half, lim = GTERNAL.wheel_radius, GTERNAL.base_length / 2, GTERNAL.max_wheel_speed
    pl, pr = np.clip((v - half * w) / r, -lim, lim), np.clip((v + half * w) / r, -lim, lim)
    return r / 2 * (pl + pr), r / (2 * half) * (pr - pl)


def generate_telemetry(robots: int = 8, samples_per_trial: int = 1000, trials=TRIALS, seed: int = 0,
                       params: RobotParams | None = None, robot_id_offset: int = 0) -> dict[str, np.ndarray]:
    """Simulated telemetry as column arrays (48,000 samples with the defaults: 8 robots x 6 x 1000).

    Every robot gets its own parameters (``sample_robot_params``) unless ``params`` is given; each
    (robot, trial) starts from rest and runs ``samples_per_trial`` samples.
    """
    rng = np.random.default_rng(seed)
    params = sample_robot_params(rng, robots) if params is None else params
    cols = {k: [] for k in COLUMNS}
    for trial in trials:
        cmds = [trial_commands(trial, samples_per_trial, rng) for _ in range(robots)]
        v = np.stack([c[0] for c in cmds], axis=1)  # [T, M]
        w = np.stack([c[1] for c in cmds], axis=1)
        model = PowerModel(params)
        p = np.stack([model.step(v[i], w[i], rng) for i in range(samples_per_trial)])  # [T, M]
        for m in range(robots):
            cols["t"].append(np.arange(samples_per_trial) / 30.0)
            cols["v"].append(v[:, m])
            cols["w"].append(w[:, m])
            cols["power_mW"].append(p[:, m])
            cols["robot_id"].append(np.full(samples_per_trial, robot_id_offset + m))
            cols["trial"].append(np.full(samples_per_trial, trial, dtype=object))
    return {k: np.concatenate(v) for k, v in cols.items()}


def write_telemetry(data: dict[str, np.ndarray], path: str | Path) -> Path:
    from fleetbench.common import atomic_write

    def w(tmp):
        with open(tmp, "w", newline="") as f:
            wr = csv.writer(f)
            wr.writerow(COLUMNS)
            for row in zip(*(data[c] for c in COLUMNS)):
                t, v, w_, p, rid, trial = row
                wr.writerow([f"{t:.4f}", f"{v:.5f}", f"{w_:.5f}", f"{p:.0f}", int(rid), trial])

    return atomic_write(path, w)


def load_telemetry(path: str | Path) -> dict[str, np.ndarray]:
    """Read and validate a telemetry CSV; problems raise :class:`TelemetryError` (one line)."""
    path = Path(path)
    if not path.is_file():
        raise TelemetryError(f"telemetry: no such file {str(path)!r}")
    with open(path, newline="") as f:
        reader = csv.reader(f)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise TelemetryError(f"telemetry: {path.name} is empty") from None
        missing = [c for c in COLUMNS if c not in header]
        if missing:
            raise TelemetryError(f"telemetry: missing column(s) {', '.join(missing)}; required: {', '.join(COLUMNS)}")
        idx = {c: header.index(c) for c in COLUMNS}
        rows = list(reader)
    if not rows:
        raise TelemetryError(f"telemetry: {path.name} has a header but no samples")
    data: dict[str, np.ndarray] = {}
    for c in ("t", "v", "w", "power_mW", "robot_id"):
        vals = np.empty(len(rows))
        for r_i, row in enumerate(rows):
            try:
                vals[r_i] = float(row[idx[c]])
            except (ValueError, IndexError):
                raise TelemetryError(f"{c}: row {r_i + 2} is not a number ({row[idx[c]] if idx[c] < len(row) else ''!r})") from None
        bad = np.flatnonzero(~np.isfinite(vals))
        if bad.size:
            raise TelemetryError(f"{c}: NaN or infinite value at row {bad[0] + 2}")
        data[c] = vals
    ids = data["robot_id"]
    bad = np.flatnonzero((ids != np.round(ids)) | (np.abs(ids) >= 2**31))
    if bad.size:
        raise TelemetryError(f"robot_id: row {bad[0] + 2} is not an integer id ({ids[bad[0]]!r})")
    data["robot_id"] = ids.astype(np.int64)
    data["trial"] = np.array([row[idx["trial"]] for row in rows], dtype=object)
    p = data["power_mW"]
    if p.max() < 50.0:
        raise TelemetryError(f"power_mW: values look like watts (max {p.max():.3g}); expected milliwatts")
    if p.min() < 0.0:
        raise TelemetryError(f"power_mW: negative power at row {int(np.argmin(p)) + 2}")
    if np.abs(data["v"]).max() > 2.0:
        raise TelemetryError(f"v: |v| up to {np.abs(data['v']).max():.3g}; expected m/s (GTernal tops out near 0.26 m/s)")
    if np.abs(data["w"]).max() > 20.0:
        raise TelemetryError(f"w: |w| up to {np.abs(data['w']).max():.3g}; expected rad/s")
    # time strictly increasing within each (robot_id, trial) run, rows in time order
    key = np.array([f"{r}|{tr}" for r, tr in zip(data["robot_id"], data["trial"])], dtype=object)
    same = key[1:] == key[:-1]
    dt = np.diff(data["t"])
    bad = np.flatnonzero(same & (dt <= 0))
    if bad.size:
        raise TelemetryError(f"t: not strictly increasing at row {bad[0] + 3} "
                             f"(robot {data['robot_id'][bad[0] + 1]}, trial {data['trial'][bad[0] + 1]})")
    from .predictor import LAGS  # the predictor's lag window: a run needs it plus one target sample

    starts = np.concatenate([[0], np.flatnonzero(~same) + 1, [len(key)]])
    lengths = np.diff(starts)
    short = np.flatnonzero(lengths < LAGS + 1)
    if short.size:
        r = starts[short[0]]
        raise TelemetryError(f"telemetry: run (robot {data['robot_id'][r]}, trial {data['trial'][r]}) has "
                             f"{lengths[short[0]]} samples; the predictor needs at least {LAGS + 1} per run")
    return data
