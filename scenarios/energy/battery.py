"""Battery dynamics and the safety mask of the fleet simulator, batched over [E, N].

Each simulator iteration every robot's power P (mW) drains its battery fraction:

    delta_b = energy_cost_multiplier * max(P - P_0, 0) * dt / capacity_J

with P_0 the robot's idle power for the mission battery's motion drain (``battery_drain="motion"``,
the default) or 0 for the total draw (``"total"``, a time-driven battery); docs/energy.md 4 argues
the choice. P comes from the autoregressive predictor fed its own predictions ("predictor", the
paper's simulation setting) or from the physical power model with noise ("measured", the
sim-to-real protocol, where the predictor is still run teacher-forced on the measured power so
its R^2 against the measurements can be reported). The mask logic (paper section 5.4, and our
"invariant" mode) lives here too; docs/energy.md explains both.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from .physics import PowerModel, RobotParams, sample_robot_params
from .predictor import LAGS, NumpyPredictor, _kernels, set_command

__all__ = ["Battery", "MASK_MODES", "BATTERY_SOURCES", "BATTERY_DRAINS", "tail_table", "reserve_table", "full_step_use"]

MASK_MODES = ("off", "threshold", "paper", "invariant")
BATTERY_SOURCES = ("predictor", "measured", "off")
BATTERY_DRAINS = ("motion", "total")


class Battery:
    """Battery state [E, N], the predictor's lag state and the mask computation."""

    def __init__(self, cfg, num_envs: int, num_agents: int, predictor: NumpyPredictor, fleet, env_rngs):
        self.cfg = cfg
        self.e, self.n = num_envs, num_agents
        self.pred = predictor
        self.fleet = fleet
        m = num_envs * num_agents
        self.level = np.full((num_envs, num_agents), cfg.initial_battery)
        self.capacity = np.full((num_envs, num_agents), cfg.capacity)
        self.idle_mW = predictor.idle_power()
        self.feat = np.zeros((m, 6 + LAGS), dtype=np.float32)  # v, w, dv, dw, |v|, |w|, lags (mW)
        self.feat[:, 6:] = self.idle_mW
        self.step_use = np.zeros((num_envs, num_agents))
        self._dt = fleet.c.time_step
        # per-iteration drain per mW, [E, N]
        self._k = cfg.energy_cost_multiplier * 1e-3 * self._dt / self.capacity
        # P_0 [E*N] (mW): the power that does not drain the mission battery
        self.off = np.full(m, self.idle_mW if cfg.battery_drain == "motion" else 0.0)
        if cfg.battery == "measured":  # each env's robots get their own physical parameters
            params = [sample_robot_params(r, num_agents) for r in env_rngs]
            self.physics = PowerModel(RobotParams(**{f.name: np.concatenate([getattr(p, f.name) for p in params])
                                                     for f in fields(RobotParams)}))
            self._r2 = np.zeros(4)  # n, sum y, sum y^2, sum residual^2
            if cfg.battery_drain == "motion":  # each robot's own idle draw, as calibrated at rest on hardware
                self.off[:] = 1e3 * self.physics.p.p_base
        # the masks' reserve after a move's settling step (mW x iterations), indexed by the steps
        # left: the lag transient ("paper": the idle draw is not charged) or everything an idle
        # robot can still draw above P_0 ("invariant"); the fleet's smallest P_0 keeps it conservative
        self._reserves: dict[str, np.ndarray] = {}
        if cfg.mask in ("paper", "invariant"):
            self.reserve_mWit = self._reserve(cfg.mask)

    def _reserve(self, mode: str) -> np.ndarray:
        """The reserve table of mask ``mode`` (built once per battery)."""
        if mode not in self._reserves:
            self._reserves[mode] = reserve_table(self.pred, self.cfg, float(self.off.min()), mode)
        return self._reserves[mode]

    # --- episode bookkeeping -------------------------------------------------------------------
    def reset(self, idx: np.ndarray, rngs) -> None:
        cfg = self.cfg
        for e in idx:
            rng = rngs[e]
            lo, hi = cfg.initial_battery - cfg.initial_battery_spread, cfg.initial_battery
            self.level[e] = rng.uniform(lo, hi, self.n) if cfg.initial_battery_spread > 0 else hi
            if cfg.capacity_spread > 0:
                self.capacity[e] = cfg.capacity * rng.uniform(1 - cfg.capacity_spread, 1 + cfg.capacity_spread, self.n)
        self._k = cfg.energy_cost_multiplier * 1e-3 * self._dt / self.capacity
        rows = (idx[:, None] * self.n + np.arange(self.n)).ravel()
        self.feat[rows, :6] = 0.0
        self.feat[rows, 6:] = self.idle_mW
        if cfg.battery == "measured":
            self.physics.reset(rows)

    # --- the hot path ----------------------------------------------------------------------------
    def run(self, v: np.ndarray, w: np.ndarray) -> None:
        """Drain every battery over one RL step from the predictor, given the applied commands
        ``v, w`` [S, E, N] of its S iterations ("predictor" mode; one compiled call)."""
        s = v.shape[0]
        self.pred.rollout(self.feat, v.reshape(s, -1), w.reshape(s, -1), _flat(self._k),
                          _flat(self.level), _flat(self.step_use), self.off, method=self.cfg.energy_method)

    def iterate(self, v: np.ndarray, w: np.ndarray, normals: np.ndarray | None = None) -> None:
        """Drain every battery for one iteration under the applied command (v, w) [E, N]
        ("measured" mode, where the physical model steps alongside)."""
        f = self.feat
        vf, wf = v.reshape(-1), w.reshape(-1)
        set_command(f, vf, wf)
        p = self.pred.fast(f, self.cfg.energy_method)  # [E*N] mW (a reused buffer)
        if self.cfg.battery == "measured":
            meas = self.physics.step(vf, wf, normals=normals)
            y = meas
            r = self._r2
            r[0] += y.size
            r[1] += y.sum()
            r[2] += (y * y).sum()
            r[3] += ((y - p) ** 2).sum()
            p = meas  # the battery follows the measurement; the predictor stays teacher-forced
        f[:, 7:] = f[:, 6:-1].copy()
        f[:, 6] = p
        use = self._k * np.maximum(p - self.off, 0.0).reshape(self.e, self.n)
        self.level -= use
        self.step_use += use

    # --- exact resume ----------------------------------------------------------------------------
    _STATE = ("level", "capacity", "feat", "step_use", "_k", "off")

    def get_state(self) -> dict:
        st = {k: getattr(self, k).copy() for k in self._STATE}
        if self.cfg.battery == "measured":
            st["physics"] = {k: getattr(self.physics, k).copy() for k in ("wheels", "activity", "filtered", "true_power")}
            st["physics_params"] = {f.name: getattr(self.physics.p, f.name).copy() for f in fields(RobotParams)}
            st["r2"] = self._r2.copy()
        return st

    def set_state(self, st: dict) -> None:
        for k in self._STATE:
            getattr(self, k)[...] = st[k]
        if self.cfg.battery == "measured":
            for k, v in st["physics"].items():
                setattr(self.physics, k, v.copy())
            self.physics.p = RobotParams(**{k: v.copy() for k, v in st["physics_params"].items()})
            self._r2[:] = st["r2"]

    def predictor_r2(self) -> float:
        """R^2 of the teacher-forced predictor against the measured power so far ("measured" mode)."""
        n, s, s2, rss = self._r2
        return float(1.0 - rss / (s2 - s * s / n)) if n > 1 else float("nan")

    # --- the safety mask -------------------------------------------------------------------------
    def mask(self, poses: np.ndarray, waypoints_all: np.ndarray, lost: np.ndarray, t: np.ndarray,
             mode: str | None = None, floor: float | None = None, only: np.ndarray | None = None) -> np.ndarray:
        """[E, N, 5] allowed actions; column 0 (null) always True. ``waypoints_all`` [E, N, 5, 2].

        ``mode`` (default: the scenario's ``mask``) and ``floor`` (the level the predicted battery
        must keep; default b_crit for "paper", b_mask for "invariant") let a scripted policy ask
        the same predictive question with its own margin (the reserve-keeping script: "paper" at
        b_mask) without changing what the environment enforces. ``only`` [E, N]: roll out just
        these robots (the others' moves count as allowed by the predictive check).
        """
        cfg = self.cfg
        mode = cfg.mask if mode is None else mode
        mask = np.ones((self.e, self.n, 5), dtype=bool)
        if mode == "off":
            return mask
        b = self.level
        move_ok = b >= cfg.b_mask  # threshold fallback
        if mode in ("paper", "invariant"):
            # A move is charged its own step and the settling step after it (null from the lag state
            # it leaves), the energy it commits through the predictor's lags (docs/energy.md 6).
            inv = mode == "invariant"
            steps_left = np.clip(cfg.horizon - t - 2, 0, cfg.horizon)[:, None]  # after the settling step [E, 1]
            reserve = self._k * self._reserve(mode)[steps_left]  # [E, N]
            # invariant: keep the idle reserve above b_mask, so that the b_mask - b_crit margin
            # absorbs the gap between the kinematic CLF prediction and the filtered command run
            if floor is None:
                floor = cfg.b_mask if inv else cfg.b_crit
            need = floor + reserve  # [E, N]
            # Predictor outputs are clamped to p_max, so one step uses at most `step_max`: a robot
            # with that much headroom for two steps cannot fail the check and is not rolled out.
            step_max = self._k * (self.pred.p_max - self.off.reshape(b.shape)) * cfg.substeps  # [E, N]
            near = (b - 2 * step_max < need) & ~lost
            band = np.flatnonzero((near if only is None else near & only).ravel())
            if band.size:
                kk = np.repeat(self._k.reshape(-1)[band], 4)  # drain per mW of each candidate [K*4]
                off = np.repeat(self.off[band], 4)  # and its P_0 [K*4]
                use, feat = self._rollout_use(poses, waypoints_all, band, kk, off)  # [K, 4] the moves, [K*4, 11] lags after
                head = b.ravel()[band][:, None] - use - need.ravel()[band][:, None]  # [K, 4]
                ok = head >= 0.0
                # the settling step, only where its worst case could matter
                close = np.flatnonzero((ok & (head < step_max.ravel()[band][:, None])).ravel())
                if close.size:
                    idle = np.zeros(close.size)
                    zeros = np.zeros((cfg.substeps, close.size))
                    self.pred.rollout(feat[close], zeros, zeros, kk[close], np.zeros(close.size), idle,
                                      off[close], method=cfg.energy_method)
                    ok.ravel()[close] = head.ravel()[close] - idle >= 0.0
                flat = mask.reshape(-1, 5)
                flat[band, 1:] &= ok
        mask[..., 1:] &= move_ok[..., None]
        mask[..., 0] = True
        return mask

    def _rollout_use(self, poses, waypoints_all, rows: np.ndarray, kk: np.ndarray,
                     off: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted battery use over one RL step for each move (actions 1-4) of robots ``rows`` [K] -> [K, 4],
        and the predictor's lag state after it [K*4, 11]; ``kk`` [K*4] is each candidate's drain per mW
        and ``off`` [K*4] its P_0.

        The candidate's commands are what the CLF controller issues toward that waypoint over the
        step (wheel-clipped, recomputed every ``filter_every`` iterations), rolled out kinematically
        from the current pose without the barrier filter: the paper's "exact (v, w) that the CLF
        controller would produce". Holding the first command instead under-predicts a move that
        starts by turning, since v grows as the heading error closes. ("invariant" mode then charges
        one idle step from the returned lag state, the transient of lags still high from moving; the
        idle tail after that is the reserve.)
        """
        cfg = self.cfg
        k = rows.size
        e_idx, n_idx = rows // self.n, rows % self.n
        pose = np.repeat(poses[e_idx, n_idx], 4, axis=0)  # [K*4, 3]
        wp = np.ascontiguousarray(waypoints_all[e_idx, n_idx, 1:].reshape(-1, 2))  # [K*4, 2]
        vs, ws = clf_commands(self.fleet, pose, wp, cfg.substeps, cfg.filter_every, cfg.energy_method)
        f = np.repeat(self.feat[rows], 4, axis=0)  # [K*4, 11]
        total = np.zeros(k * 4)
        self.pred.rollout(f, vs, ws, kk, np.zeros(k * 4), total, off, method=self.cfg.energy_method)
        return total.reshape(k, 4), f


def clf_commands(fleet, pose: np.ndarray, wp: np.ndarray, substeps: int, filter_every: int,
                 method: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """(v, w) [S, M] that the CLF issues toward ``wp`` [M, 2] from ``pose`` [M, 3] over one step,
    rolled out kinematically (wheel-clipped, no barrier). "kernel"/"auto": one compiled call;
    "numpy": the fleet's own controller, clipping and integration per iteration (the reference)."""
    vs, ws = np.empty((substeps, len(pose))), np.empty((substeps, len(pose)))
    if method in ("auto", "kernel", "blas") and _kernels()[2] is not None:
        c = fleet.c
        _kernels()[2](np.ascontiguousarray(pose, dtype=np.float64), wp, c.clf_linear_gain, c.clf_angular_gain,
                    c.wheel_radius, c.base_length, c.max_wheel_speed, c.time_step, filter_every, vs, ws)
        return vs, ws
    for it in range(substeps):
        if it % filter_every == 0:
            dxu = fleet.clip_wheels(fleet.clf(pose, wp))  # [M, 2]
        vs[it], ws[it] = dxu[:, 0], dxu[:, 1]
        pose = fleet.integrate(pose, dxu)
    return vs, ws


def _flat(a: np.ndarray) -> np.ndarray:
    """A 1-D view of ``a`` (raises rather than copy: the rollout writes through it)."""
    flat = a.view()
    flat.shape = (-1,)
    return flat


def tail_table(pred: NumpyPredictor, substeps: int, horizon: int, off: float) -> np.ndarray:
    """``R[s]`` (mW x iterations): the most energy above ``off`` an idle robot can still draw in the
    ``s`` RL steps after a move's settling step, over start lag states across the telemetry's range
    (1 to 8 W), plus a 1% margin. ``R[s] - R[s - 1]`` is one idle step's share; with ``off`` the idle
    power the table converges to the predictor's lag transient, with ``off = 0`` it grows by the idle
    draw per step. The masks' reserve (docs/energy.md 6)."""
    key = (id(pred), substeps, horizon, float(off))
    if key not in _TAILS:
        starts = np.linspace(1000.0, pred.p_max, 64)
        f = np.zeros((starts.size, 6 + LAGS), dtype=np.float32)
        f[:, 6:] = starts[:, None]
        zeros = np.zeros((substeps, starts.size))
        k, offs = np.ones(starts.size), np.full(starts.size, float(off))
        pred.rollout(f, zeros, zeros, k, np.zeros(starts.size), np.zeros(starts.size), offs, method="numpy")  # settle
        cum = np.zeros((horizon + 1, starts.size))
        for st in range(1, horizon + 1):
            use = np.zeros(starts.size)
            pred.rollout(f, zeros, zeros, k, np.zeros(starts.size), use, offs, method="numpy")
            cum[st] = cum[st - 1] + use
        _TAILS[key] = 1.01 * cum.max(axis=1)
    return _TAILS[key]


_TAILS: dict[tuple, object] = {}  # tail tables and peaks, per predictor and settings


def reserve_table(pred: NumpyPredictor, cfg, off: float, mode: str | None = None) -> np.ndarray:
    """The masks' reserve after a move's settling step, ``[horizon + 1]`` (mW x iterations) by steps left.

    "paper": the predictor's lag transient above its idle power, whatever the steps left (the idle
    draw itself is not charged, as in the paper's one-step check). "invariant": everything an idle
    robot can still draw above ``off`` to the horizon, and per step left at least the peak idle
    excess after settling (an allowance that absorbs most barrier pushes).
    """
    if (cfg.mask if mode is None else mode) == "paper":
        return np.full(cfg.horizon + 1, tail_table(pred, cfg.substeps, cfg.horizon, pred.idle_power())[-1])
    table = tail_table(pred, cfg.substeps, cfg.horizon, off)
    peak = idle_excess_peak(pred, cfg.substeps, off)
    return np.maximum(table, np.arange(cfg.horizon + 1) * peak * cfg.substeps)


def idle_excess_peak(pred: NumpyPredictor, substeps: int, off: float) -> float:
    """Largest idle power above ``off`` (mW) after a settling step, from any start lag state between
    1 and 8 W, plus 1% of the power: the invariant mask's per-step allowance. It is not a bound on
    barrier pushes (nothing per robot is, docs/energy.md 6), but absorbs most of them."""
    key = ("peak", id(pred), substeps, float(off))
    if key in _TAILS:
        return _TAILS[key]
    starts = np.linspace(1000.0, pred.p_max, 64)
    f = np.zeros((starts.size, 6 + LAGS), dtype=np.float32)
    f[:, 6:] = starts[:, None]
    worst = pred.idle_power()
    for it in range(30 * 20):
        p = pred.fast(f)
        if it >= substeps:
            worst = max(worst, float(p.max()))
        f[:, 7:] = f[:, 6:-1].copy()
        f[:, 6] = p
    _TAILS[key] = max(1.01 * worst - off, 0.0)
    return _TAILS[key]


def full_step_use(pred: NumpyPredictor, substeps: int, k: float, off: float, v: float = 0.2) -> float:
    """Battery use of one RL step driven straight at full speed ``v`` (m/s) from rest and idle lags.

    The unit of the scenario's ``energy`` reward term: it makes the term's scale independent of the
    capacity and of the drain mode, so that the paper's beta means what it says (docs/energy.md 5).
    """
    f = np.zeros((1, 6 + LAGS), dtype=np.float32)
    f[:, 6:] = pred.idle_power()
    use = np.zeros(1)
    pred.rollout(f, np.full((substeps, 1), v), np.zeros((substeps, 1)), np.array([k]), np.zeros(1), use,
                 np.array([off]), method="numpy")
    return float(use[0])
