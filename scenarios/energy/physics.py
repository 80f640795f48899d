"""A physical power model of the GTernal robot, batched over robots, at the testbed's 30 Hz.

The battery line (what the INA260 measures) feeds the electronics and, through a boost converter
and an H-bridge, two 6 V 100:1 micro metal gear motors driving 0.016 m wheels on a 0.105 m axle.
Per sample (dt = 1/30 s):

    wheel speed      w_k <- w_k + (dt / tau_w) (w_cmd_k - w_k)      wheel PID tracking, first order
    load torque      tau_k = J_eff alpha_k + tau_roll s(w_k)          acceleration + rolling resistance
    motor current    I_k = s(w_k) (I_c + b |w_k|) + tau_k / k_t      gearbox friction + torque
    motor power      P_k = max(0, I_k^2 R + k_e w_k I_k) / eta_d      copper loss + back-EMF; no regen
    electronics      P_e = P_base + AR(1) activity fluctuation
    true power       P = P_e + P_L + P_R
    measured         first-order electrical/driver + INA260 averaging lag tau_e, then white noise
                     (sensor floor + PWM ripple growing with wheel speed), 10 mW quantisation

``s(w) = tanh(w / 0.3 rad/s)`` smooths the friction sign. All constants, their sources and the
calibration against the published facts (about 3.5 W while driving, lag-1 autocorrelation about
0.95) are in docs/energy.md.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ["GTernalConstants", "GTERNAL", "RobotParams", "sample_robot_params", "PowerModel"]


@dataclass(frozen=True)
class GTernalConstants:
    """Nominal GTernal electrical and mechanical constants (SI units; see docs/energy.md)."""

    dt: float = 1.0 / 30.0  # INA260 read synchronised with the 30 Hz command rate
    wheel_radius: float = 0.016
    base_length: float = 0.105
    p_base: float = 1.55  # W: Raspberry Pi 4B headless (~1.25 W) + Teensy 4.0 (~0.25 W) + sensors, via regulator
    activity_sigma: float = 0.020  # W: stationary std of the electronics' load fluctuation
    activity_tau: float = 2.0  # s: its correlation time (CPU/Wi-Fi activity)
    motor_resistance: float = 3.75  # ohm: 6 V / 1.6 A stall current
    motor_ke: float = 0.17  # V s/rad at the output shaft: (6 V - I0 R) / 33.5 rad/s no-load
    motor_kt: float = 0.136  # N m/A at the output: k_e times ~0.8 gearbox efficiency
    friction_current: float = 0.27  # A: loaded-gearbox Coulomb friction (HP motor, robot weight on wheels)
    viscous_current: float = 0.006  # A per rad/s of wheel speed
    inertia: float = 8.0e-5  # kg m^2 per wheel: reflected rotor (G^2 J_r) + half the robot mass at r^2
    rolling_torque: float = 7.5e-4  # N m per wheel: 0.32 kg * g * c_rr 0.03 / 2 * r
    driver_efficiency: float = 0.85  # boost converter + H-bridge
    wheel_tau: float = 0.06  # s: wheel PID tracking time constant
    electrical_tau: float = 0.10  # s: driver/electrical + INA260 averaging lag of the measured power
    ripple_sigma: float = 0.13  # W at full wheel speed: PWM/commutation ripple seen by the INA260 (white)
    noise_sigma: float = 0.015  # W: INA260 measurement noise
    quantum: float = 0.010  # W: INA260 power LSB (10 mW)
    max_wheel_speed: float = 12.5  # rad/s


GTERNAL = GTernalConstants()


@dataclass
class RobotParams:
    """Per-robot parameters ``[M]`` (manufacturing spread of motors, gearboxes and electronics)."""

    p_base: np.ndarray
    motor_resistance: np.ndarray
    motor_ke: np.ndarray
    friction_current: np.ndarray
    viscous_current: np.ndarray
    wheel_tau: np.ndarray

    def take(self, idx) -> "RobotParams":
        return RobotParams(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})


#: Relative spread (std) of each per-robot parameter around its nominal value.
SPREAD = {"p_base": 0.05, "motor_resistance": 0.08, "motor_ke": 0.05, "friction_current": 0.15,
          "viscous_current": 0.20, "wheel_tau": 0.15}


def sample_robot_params(rng: np.random.Generator, m: int, c: GTernalConstants = GTERNAL,
                        spread: float = 1.0) -> RobotParams:
    """Draw ``m`` robots; ``spread`` scales every relative std (0 = identical nominal robots)."""
    vals = {}
    for name, rel in SPREAD.items():
        nominal = getattr(c, name)
        vals[name] = nominal * np.clip(1.0 + spread * rel * rng.standard_normal(m), 0.5, 1.5)
    return RobotParams(**vals)


class PowerModel:
    """Stateful power model for ``M`` robots. ``step(v, w, rng)`` -> measured power [M] in mW.

    ``v``, ``w`` are the commanded unicycle velocities for this sample (arrays [M]).
    """

    def __init__(self, params: RobotParams, c: GTernalConstants = GTERNAL):
        self.c = c
        self.p = params
        m = len(params.p_base)
        self.wheels = np.zeros((m, 2))  # actual wheel speeds (left, right), rad/s
        self.activity = np.zeros(m)
        self.filtered = params.p_base.copy()  # lagged true power, W
        self.true_power = params.p_base.copy()

    def reset(self, idx=None) -> None:
        idx = slice(None) if idx is None else idx
        self.wheels[idx] = 0.0
        self.activity[idx] = 0.0
        self.filtered[idx] = self.p.p_base[idx]

    def motor_power(self, w_prev: np.ndarray, w_new: np.ndarray) -> np.ndarray:
        """Battery-side power of the two motors [M] (W) for a change of wheel speeds [M, 2]."""
        c, p = self.c, self.p
        alpha = (w_new - w_prev) / c.dt
        sgn = np.tanh(w_new / 0.3)
        torque = c.inertia * alpha + c.rolling_torque * sgn
        current = sgn * (p.friction_current[:, None] + p.viscous_current[:, None] * np.abs(w_new)) + torque / c.motor_kt
        pm = current * current * p.motor_resistance[:, None] + p.motor_ke[:, None] * w_new * current
        return np.maximum(pm, 0.0).sum(axis=1) / c.driver_efficiency

    def step(self, v: np.ndarray, w: np.ndarray, rng: np.random.Generator | None = None,
             normals: np.ndarray | None = None) -> np.ndarray:
        """One 30 Hz sample. Randomness comes from ``rng`` or from pre-drawn ``normals [2, M]``."""
        c, p = self.c, self.p
        m = len(v)
        z = rng.standard_normal((2, m)) if normals is None else normals
        r, half = c.wheel_radius, c.base_length / 2
        cmd = np.stack([(v - half * w) / r, (v + half * w) / r], axis=1)
        cmd = np.clip(cmd, -c.max_wheel_speed, c.max_wheel_speed)
        w_prev = self.wheels.copy()
        self.wheels = w_prev + (c.dt / p.wheel_tau[:, None]) * (cmd - w_prev)
        rho = np.exp(-c.dt / c.activity_tau)
        self.activity = rho * self.activity + np.sqrt(1 - rho**2) * c.activity_sigma * z[0]
        self.true_power = p.p_base + self.activity + self.motor_power(w_prev, self.wheels)
        a = c.dt / (c.electrical_tau + c.dt)
        self.filtered = self.filtered + a * (self.true_power - self.filtered)
        # PWM / commutation ripple aliased into the INA260 conversion: white, grows with wheel speed
        speed = np.abs(self.wheels).sum(axis=1) / (2 * c.max_wheel_speed)
        sigma = c.noise_sigma + c.ripple_sigma * np.sqrt(speed)
        measured = self.filtered + sigma * z[1]
        q = c.quantum * 1e3  # mW
        return np.round(measured * (1e3 / q)) * q  # mW, in 10 mW steps
