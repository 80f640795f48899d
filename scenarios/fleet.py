"""Batched Robotarium fleet kinematics: CLF controller, SI/unicycle maps, barrier filter, integration.

Everything here works on arrays shaped ``[E, N, ...]`` (environments x robots) with no Python loop
over robots or environments. Constants are the classic ``rps`` simulator's (docs/reference.md, section 1).
The scenario (``navigation.py``) owns the RL step; this module owns one simulator iteration.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .cbf import ARENA, QPStatus, _filter, pairs, solve_barrier_qp

__all__ = ["RobotariumConstants", "ROBOTARIUM", "CERTIFICATES", "robotarium_constants", "FleetSim", "IterationStats", "wrap_angle"]


def wrap_angle(th: np.ndarray) -> np.ndarray:
    """Wrap to [-pi, pi]. One Euler step turns by at most dt * w_max (0.12 rad), so one 2 pi shift
    suffices; it equals the testbed's atan2(sin, cos) up to rounding and costs two cheap calls."""
    return np.where(th > np.pi, th - 2 * np.pi, np.where(th < -np.pi, th + 2 * np.pi, th))


@dataclass(frozen=True)
class RobotariumConstants:
    """The classic Robotarium simulator's physical constants (metres, seconds, radians)."""

    time_step: float = 0.033
    arena: tuple[float, float, float, float] = ARENA  # x_min, x_max, y_min, y_max
    wheel_radius: float = 0.016
    base_length: float = 0.105
    max_linear_velocity: float = 0.2
    max_wheel_speed: float = 12.5  # = max_linear_velocity / wheel_radius
    robot_diameter: float = 0.11  # a collision: two centres closer than this (the official validator's rule)
    clf_linear_gain: float = 0.8
    clf_angular_gain: float = 3.0
    projection_distance: float = 0.05
    si_angular_limit: float = np.pi  # SI -> unicycle map clips w to +-pi
    safety_radius: float = 0.17  # at the projected point (0.12 + projection distance)
    barrier_gain: float = 100.0
    boundary_gain: float = 0.4
    magnitude_limit: float = 0.2


ROBOTARIUM = RobotariumConstants()

#: Barrier certificates by name: (projection distance l, safety radius r_s at the projected points).
#: The certificate keeps projected points r_s apart, so centres at least r_s - 2 l apart.
#: "physical" (the default since environment v2): r_s - 2 l = 0.12 m >= the robot diameter 0.11 m
#: (1 cm for discretisation and wheel clipping), so the certificate implies the testbed's collision
#: rule; "classic": the official examples' defaults (0.12 + 0.05, l = 0.05), 0.07 m apart back to
#: back. docs/scenarios.md argues the choice.
CERTIFICATES = {"physical": {"projection_distance": 0.03, "safety_radius": 0.18},
                "classic": {"projection_distance": 0.05, "safety_radius": 0.17}}


def robotarium_constants(certificate: str = "physical") -> RobotariumConstants:
    """The testbed's constants with the named barrier certificate."""
    return dataclasses.replace(ROBOTARIUM, **CERTIFICATES[certificate])


@dataclass
class IterationStats:
    """Counters accumulated over simulator iterations, one entry per environment ``[E]``."""

    collisions: np.ndarray
    boundary_violations: np.ndarray
    solver_fallbacks: np.ndarray  # Clarabel had to answer
    solver_brakes: np.ndarray  # no verified answer: the env braked

    @classmethod
    def zeros(cls, e: int) -> "IterationStats":
        z = lambda: np.zeros(e, dtype=np.int64)  # noqa: E731
        return cls(z(), z(), z(), z())


class FleetSim:
    """Stateless helpers bound to one set of constants; state lives in the caller's arrays."""

    def __init__(self, constants: RobotariumConstants = ROBOTARIUM, qp_method: str = "auto"):
        self.c = constants
        self.qp_method = qp_method

    # --- controllers and maps -------------------------------------------------------------
    def clf(self, poses: np.ndarray, waypoints: np.ndarray) -> np.ndarray:
        """CLF unicycle position controller toward waypoints. poses [E,N,3], waypoints [E,N,2] -> dxu [E,N,2].

        v = kv * d * cos(phi - th), w = kw * d * sin(phi - th) written without atan2:
        d cos(phi - th) = e . heading and d sin(phi - th) = heading x e.
        """
        ex = waypoints[..., 0] - poses[..., 0]
        ey = waypoints[..., 1] - poses[..., 1]
        c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
        return np.stack([self.c.clf_linear_gain * (c * ex + s * ey),
                         self.c.clf_angular_gain * (c * ey - s * ex)], axis=-1)

    def barrier(self, poses: np.ndarray, dxu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unicycle barrier certificate with boundary: map to SI at the projected point, filter, map back."""
        l = self.c.projection_distance
        c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
        v, w = dxu[..., 0], dxu[..., 1]
        x_si = poses[..., :2] + l * np.stack([c, s], axis=-1)  # [E, N, 2]
        dxi = np.stack([c * v - l * s * w, s * v + l * c * w], axis=-1)  # [E, N, 2]
        dxi, status = solve_barrier_qp(x_si, dxi, safety_radius=self.c.safety_radius,
                                       barrier_gain=self.c.barrier_gain,
                                       magnitude_limit=self.c.magnitude_limit, boundary=True,
                                       boundary_points=self.c.arena, boundary_gain=self.c.boundary_gain,
                                       method=self.qp_method)
        v = c * dxi[..., 0] + s * dxi[..., 1]
        w = np.clip((c * dxi[..., 1] - s * dxi[..., 0]) / l, -self.c.si_angular_limit, self.c.si_angular_limit)
        return np.stack([v, w], axis=-1), status

    def clip_wheels(self, dxu: np.ndarray) -> np.ndarray:
        """Robotarium ``step()`` thresholding: clip each wheel speed to +-max_wheel_speed."""
        r, l, lim = self.c.wheel_radius, self.c.base_length, self.c.max_wheel_speed
        v, w = dxu[..., 0], dxu[..., 1]
        phi_l = np.clip((2 * v - l * w) / (2 * r), -lim, lim)
        phi_r = np.clip((2 * v + l * w) / (2 * r), -lim, lim)
        return np.stack([r / 2 * (phi_l + phi_r), r / l * (phi_r - phi_l)], axis=-1)

    def integrate(self, poses: np.ndarray, dxu: np.ndarray) -> np.ndarray:
        """Forward Euler with angle wrapping; dxu must already be wheel-clipped. Returns new poses."""
        dt = self.c.time_step
        th = poses[..., 2]
        v, w = dxu[..., 0], dxu[..., 1]
        return np.stack([poses[..., 0] + dt * v * np.cos(th), poses[..., 1] + dt * v * np.sin(th),
                         wrap_angle(th + dt * w)], axis=-1)

    # --- what the testbed counts ----------------------------------------------------------
    def collisions(self, poses: np.ndarray) -> np.ndarray:
        """Number of colliding pairs per env [E]: centres closer than the robot's diameter (the
        official validator's rule)."""
        n = poses.shape[1]
        if n < 2:
            return np.zeros(poses.shape[0], dtype=np.int64)
        i, j = pairs(n)
        d = poses[:, i, :2] - poses[:, j, :2]
        return np.sum(np.sum(d * d, axis=-1) < self.c.robot_diameter**2, axis=1)

    def boundary_violations(self, poses: np.ndarray) -> np.ndarray:
        """Robots whose centre lies outside the arena box, per env [E]."""
        x_min, x_max, y_min, y_max = self.c.arena
        x, y = poses[..., 0], poses[..., 1]
        return np.sum((x < x_min) | (x > x_max) | (y < y_min) | (y > y_max), axis=1)

    # --- one simulator iteration (the hot path) --------------------------------------------
    def iterate(self, x: np.ndarray, y: np.ndarray, th: np.ndarray, wx: np.ndarray, wy: np.ndarray,
                stats: IterationStats, held: tuple[np.ndarray, np.ndarray] | None = None,
                qp_warm: np.ndarray | None = None, fixed: np.ndarray | None = None):
        """One testbed iteration on split state arrays, each ``[E, N]``.

        CLF toward (wx, wy) -> unicycle barrier (unless ``held`` repeats the last filtered command)
        -> wheel clipping -> forward Euler -> counters. Returns ``(x, y, th, v, w)`` where (v, w) is
        the applied, wheel-clipped command: what the robots execute and what drains the battery.
        ``qp_warm`` ([E, M] uint8, see :func:`cbf.qp_rows`) carries the barrier QP's active rows
        from one iteration to the next (a warm start; the answer does not depend on it beyond
        rounding); pass the same array to consecutive iteration calls. ``fixed`` [E, N] (bool or
        None): robots held still, velocity 0, that the barrier makes the others keep clear of.
        The arithmetic is the same as :meth:`clf`, :meth:`barrier`, :meth:`clip_wheels` and
        :meth:`integrate`, fused to keep the number of numpy calls low.
        """
        k = self.c
        c, s = np.cos(th), np.sin(th)
        if held is None:
            ex, ey = wx - x, wy - y
            v = k.clf_linear_gain * (c * ex + s * ey)
            w = k.clf_angular_gain * (c * ey - s * ex)
            l = k.projection_distance
            lw = l * w
            uxn, uyn = c * v - s * lw, s * v + c * lw
            ux, uy, status = _filter(x + l * c, y + l * s, uxn, uyn, k.safety_radius, k.barrier_gain,
                                     k.magnitude_limit, True, k.arena, k.boundary_gain, self.qp_method, qp_warm,
                                     fixed)
            if status.any():
                stats.solver_fallbacks += status == QPStatus.CLARABEL
                stats.solver_brakes += status == QPStatus.BRAKE
            v = c * ux + s * uy
            w = np.clip((c * uy - s * ux) * (1.0 / l), -k.si_angular_limit, k.si_angular_limit)
            # wheel clipping (Robotarium step())
            r, b, lim = k.wheel_radius, k.base_length, k.max_wheel_speed
            phi_l = np.clip((v - 0.5 * b * w) * (1.0 / r), -lim, lim)
            phi_r = np.clip((v + 0.5 * b * w) * (1.0 / r), -lim, lim)
            v = (0.5 * r) * (phi_l + phi_r)
            w = (r / b) * (phi_r - phi_l)
        else:
            v, w = held
        dt = k.time_step
        x = x + (dt * c) * v
        y = y + (dt * s) * v
        th = wrap_angle(th + dt * w)
        # what the testbed counts, at the new state: centres closer than a robot's diameter
        if x.shape[1] > 1:
            i, j = pairs(x.shape[1])
            dx, dy = x[:, i] - x[:, j], y[:, i] - y[:, j]
            stats.collisions += np.count_nonzero(dx * dx + dy * dy < k.robot_diameter**2, axis=1)
        x_min, x_max, y_min, y_max = k.arena
        stats.boundary_violations += np.count_nonzero((x < x_min) | (x > x_max) | (y < y_min) | (y > y_max), axis=1)
        return x, y, th, v, w
