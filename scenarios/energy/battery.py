"""Battery dynamics and the safety mask of the fleet simulator, batched over [E, N].

Each simulator iteration every robot's power P (mW) drains its battery fraction:

    delta_b = energy_cost_multiplier * P * dt / capacity_J        (delta_b >= 0 since P >= 0)

where P comes from the autoregressive predictor fed its own predictions ("predictor", the
paper's simulation setting) or from the physical power model with noise ("measured", the
sim-to-real protocol, where the predictor is still run teacher-forced on the measured power so
its R^2 against the measurements can be reported). The mask logic (paper section 5.4, and our
"invariant" mode) lives here too; docs/energy.md explains both.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from .physics import PowerModel, RobotParams, sample_robot_params
from .predictor import LAGS, NumpyPredictor, set_command

__all__ = ["Battery", "MASK_MODES", "BATTERY_SOURCES", "idle_tail_bound"]

MASK_MODES = ("off", "threshold", "paper", "invariant")
BATTERY_SOURCES = ("predictor", "measured", "off")


class Battery:
    """Battery state [E, N], the predictor's lag state and the mask computation."""

    def __init__(self, cfg, num_envs: int, num_agents: int, predictor: NumpyPredictor, fleet, env_rngs):
        self.cfg = cfg
        self.e, self.n = num_envs, num_agents
        self.pred = predictor
        self.fleet = fleet
        m = num_envs * num_agents
        self.level = np.full((num_envs, num_agents), cfg.initial_battery)
        self.capacity = np.full((num_envs, num_agents), cfg.capacity_J)
        self.idle_mW = predictor.idle_power()
        self.feat = np.zeros((m, 6 + LAGS), dtype=np.float32)  # v, w, dv, dw, |v|, |w|, lags (mW)
        self.feat[:, 6:] = self.idle_mW
        self.step_use = np.zeros((num_envs, num_agents))
        self._dt = fleet.c.time_step
        # per-iteration drain per mW, [E, N]
        self._k = cfg.energy_cost_multiplier * 1e-3 * self._dt / self.capacity
        if cfg.battery == "measured":  # each env's robots get their own physical parameters
            params = [sample_robot_params(r, num_agents) for r in env_rngs]
            self.physics = PowerModel(RobotParams(**{f.name: np.concatenate([getattr(p, f.name) for p in params])
                                                     for f in fields(RobotParams)}))
            self._r2 = np.zeros(4)  # n, sum y, sum y^2, sum residual^2
        # the idle tail bound used by the invariant mask
        self.idle_tail_mW = idle_tail_bound(predictor, cfg.substeps) if cfg.mask == "invariant" else self.idle_mW

    # --- episode bookkeeping -------------------------------------------------------------------
    def reset(self, idx: np.ndarray, rngs) -> None:
        cfg = self.cfg
        for e in idx:
            rng = rngs[e]
            lo, hi = cfg.initial_battery - cfg.initial_battery_spread, cfg.initial_battery
            self.level[e] = rng.uniform(lo, hi, self.n) if cfg.initial_battery_spread > 0 else hi
            if cfg.capacity_spread > 0:
                self.capacity[e] = cfg.capacity_J * rng.uniform(1 - cfg.capacity_spread, 1 + cfg.capacity_spread, self.n)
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
                          _flat(self.level), _flat(self.step_use), method=self.cfg.energy_method)

    def iterate(self, v: np.ndarray, w: np.ndarray, normals: np.ndarray | None = None) -> None:
        """Drain every battery for one iteration under the applied command (v, w) [E, N]
        ("measured" mode, where the physical model steps alongside)."""
        f = self.feat
        vf, wf = v.reshape(-1), w.reshape(-1)
        set_command(f, vf, wf)
        p = self.pred.fast(f)  # [E*N] mW (a reused buffer)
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
        use = self._k * p.reshape(self.e, self.n)
        self.level -= use
        self.step_use += use

    # --- exact resume ----------------------------------------------------------------------------
    _STATE = ("level", "capacity", "feat", "step_use", "_k")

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
    def mask(self, poses: np.ndarray, waypoints_all: np.ndarray, lost: np.ndarray, t: np.ndarray) -> np.ndarray:
        """[E, N, 5] allowed actions; column 0 (null) always True. ``waypoints_all`` [E, N, 5, 2]."""
        cfg = self.cfg
        mask = np.ones((self.e, self.n, 5), dtype=bool)
        if cfg.mask == "off":
            return mask
        b = self.level
        move_ok = b >= cfg.b_mask  # threshold fallback
        if cfg.mask in ("paper", "invariant"):
            inv = cfg.mask == "invariant"
            steps_left = np.maximum(cfg.horizon - t - 1, 0)[:, None]  # RL steps after this one [E, 1]
            reserve = self._k * self.idle_tail_mW * cfg.substeps * steps_left if inv else np.zeros_like(b)
            # invariant: keep the idle reserve above b_mask, so that the b_mask - b_crit margin
            # absorbs the gap between the held-command prediction and the filtered command run
            need = (cfg.b_mask if inv else cfg.b_crit) + reserve  # [E, N]
            # Predictor outputs are clamped to p_max, so one step uses at most `step_max`: a robot
            # with that much headroom per predicted step cannot fail the check and is not rolled out.
            step_max = self._k * self.pred.p_max * cfg.substeps  # [E, N]
            band = np.flatnonzero((b - step_max * (2 if inv else 1) < need).ravel() & ~lost.ravel())
            if band.size:
                kk = np.repeat(self._k.reshape(-1)[band], 4)  # drain per mW of each candidate [K*4]
                use, feat = self._rollout_use(poses, waypoints_all, band, kk)  # [K, 4] the moves, [K*4, 11] lags after
                head = b.ravel()[band][:, None] - use - need.ravel()[band][:, None]  # [K, 4]
                ok = head >= 0.0
                if inv:  # the idle step after the move, only where its worst case could matter
                    close = np.flatnonzero((ok & (head < step_max.ravel()[band][:, None])).ravel())
                    if close.size:
                        idle = np.zeros(close.size)
                        zeros = np.zeros((cfg.substeps, close.size))
                        self.pred.rollout(feat[close], zeros, zeros, kk[close], np.zeros(close.size), idle,
                                          method=cfg.energy_method)
                        ok.ravel()[close] = head.ravel()[close] - idle >= 0.0
                flat = mask.reshape(-1, 5)
                flat[band, 1:] &= ok
        mask[..., 1:] &= move_ok[..., None]
        mask[..., 0] = True
        return mask

    def _rollout_use(self, poses, waypoints_all, rows: np.ndarray, kk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted battery use over one RL step for each move (actions 1-4) of robots ``rows`` [K] -> [K, 4],
        and the predictor's lag state after it [K*4, 11]; ``kk`` [K*4] is each candidate's drain per mW.

        The candidate's command is what the CLF controller issues toward that waypoint from the
        current pose (wheel-clipped), held for the whole step: the CLF command only shrinks as the
        robot closes in, so holding its first value over-estimates the step's motion. ("invariant"
        mode then charges one idle step from the returned lag state, the transient of lags still
        high from moving; the idle tail after that is the reserve.)
        """
        cfg = self.cfg
        k = rows.size
        e_idx, n_idx = rows // self.n, rows % self.n
        pose = poses[e_idx, n_idx][:, None, :]  # [K, 1, 3]
        dxu = self.fleet.clip_wheels(self.fleet.clf(pose, waypoints_all[e_idx, n_idx, 1:]))  # [K, 4, 2]
        f = np.repeat(self.feat[rows], 4, axis=0)  # [K*4, 11]
        v, w = dxu[..., 0].reshape(-1), dxu[..., 1].reshape(-1)
        sub = cfg.substeps
        vs, ws = np.empty((sub, k * 4)), np.empty((sub, k * 4))
        vs[:], ws[:] = v, w  # the first CLF command, held
        total = np.zeros(k * 4)
        self.pred.rollout(f, vs, ws, kk, np.zeros(k * 4), total, method=self.cfg.energy_method)
        return total.reshape(k, 4), f


def _flat(a: np.ndarray) -> np.ndarray:
    """A 1-D view of ``a`` (raises rather than copy: the rollout writes through it)."""
    flat = a.view()
    flat.shape = (-1,)
    return flat


def idle_tail_bound(pred: NumpyPredictor, substeps: int) -> float:
    """Largest idle power the predictor produces after one idle RL step, from any start lag state.

    Rolled out from lag states spanning the telemetry's range (1 to 8 W); it bounds the idle
    reserve's power per iteration in "invariant" mode. A margin of 1% absorbs the grid.
    """
    starts = np.linspace(1000.0, pred.p_max, 64)
    f = np.zeros((starts.size, 6 + LAGS), dtype=np.float32)
    f[:, 6:] = starts[:, None]
    worst = 0.0
    for it in range(30 * 20):
        p = pred.fast(f)
        if it >= substeps:
            worst = max(worst, float(p.max()))
        f[:, 7:] = f[:, 6:-1].copy()
        f[:, 6] = p
    return 1.01 * max(worst, pred.idle_power())
