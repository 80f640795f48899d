"""A Robotarium-compatible facade on fleetbench's simulator (the classic ``rps`` testbed interface).

A testbed script written as::

    r = Robotarium(number_of_robots=N, show_figure=False, initial_conditions=x0, sim_in_real_time=False)
    for _ in range(T):
        x = r.get_poses()                      # 3 x N
        dxu = ...                              # 2 x N unicycle command (v, w)
        r.set_velocities(np.arange(N), dxu)
        r.step()
    r.call_at_scripts_end()

runs unchanged on it. ``step()`` clips wheel speeds and integrates exactly as the testbed
simulator does and counts collisions and boundary violations the same way. The utilities the
testbed ships (CLF controller, barrier certificates, SI/unicycle maps) are provided below with the
classic factory names, backed by the batched implementations in ``fleet.py`` and ``cbf.py``.
"""

from __future__ import annotations

import numpy as np

from .fleet import ROBOTARIUM, FleetSim, IterationStats
from .registry import ConfigError

__all__ = ["Robotarium", "create_clf_unicycle_position_controller",
           "create_unicycle_barrier_certificate_with_boundary", "create_si_to_uni_mapping",
           "create_si_to_uni_dynamics_with_backwards_motion", "generate_initial_conditions", "at_pose", "at_position"]


class Robotarium:
    """The classic testbed object, backed by :class:`~scenarios.fleet.FleetSim` with E = 1."""

    def __init__(self, number_of_robots: int = -1, show_figure: bool = False, sim_in_real_time: bool = False,
                 initial_conditions: np.ndarray | None = None, **_ignored):
        if initial_conditions is not None and np.size(initial_conditions):
            x0 = np.asarray(initial_conditions, dtype=np.float64)
            if x0.ndim != 2 or x0.shape[0] != 3:
                raise ConfigError(f"initial_conditions: must be a 3 x N array, got shape {x0.shape}")
            if number_of_robots not in (-1, x0.shape[1]):
                raise ConfigError(f"initial_conditions: has {x0.shape[1]} columns but number_of_robots = {number_of_robots}")
            number_of_robots = x0.shape[1]
        else:
            if number_of_robots < 1:
                raise ConfigError(f"number_of_robots: must be >= 1, got {number_of_robots}")
            x0 = generate_initial_conditions(number_of_robots)
        self.number_of_robots = int(number_of_robots)
        self.show_figure = show_figure  # no figure is drawn: fleetbench renders offline
        self.sim_in_real_time = sim_in_real_time
        self.time_step = ROBOTARIUM.time_step
        a = ROBOTARIUM.arena
        self.boundaries = [a[0], a[2], a[1] - a[0], a[3] - a[2]]  # x, y, width, height (classic layout)
        self._fleet = FleetSim(ROBOTARIUM)
        self.poses = x0.copy()
        self.poses[2] = np.arctan2(np.sin(x0[2]), np.cos(x0[2]))
        self.velocities = np.zeros((2, self.number_of_robots))
        self._stats = IterationStats.zeros(1)
        self._poses_read = False
        self.iterations = 0

    def get_poses(self) -> np.ndarray:
        if self._poses_read:
            raise RuntimeError("get_poses() called twice without a step() in between (the testbed forbids it)")
        self._poses_read = True
        return self.poses.copy()

    def set_velocities(self, ids, velocities: np.ndarray) -> None:
        velocities = np.asarray(velocities, dtype=np.float64)
        self.velocities[:, ids] = velocities

    def step(self) -> None:
        if not self._poses_read:
            raise RuntimeError("step() called without get_poses() first (the testbed requires them to alternate)")
        self._poses_read = False
        dxu = self._fleet.clip_wheels(self.velocities.T[None])  # [1, N, 2]
        poses = self._fleet.integrate(self.poses.T[None], dxu)
        self._stats.collisions += self._fleet.collisions(poses)
        self._stats.boundary_violations += self._fleet.boundary_violations(poses)
        self.velocities = dxu[0].T.copy()
        self.poses = poses[0].T.copy()
        self.iterations += 1

    @property
    def errors(self) -> dict[str, int]:
        return {"collision": int(self._stats.collisions[0]), "boundary": int(self._stats.boundary_violations[0])}

    def call_at_scripts_end(self) -> None:
        e = self.errors
        print(f"##### fleetbench Robotarium: {self.iterations} iterations, "
              f"{e['collision']} collisions, {e['boundary']} boundary violations #####")


# --- the testbed's utilities (classic factory names; 3 x N / 2 x N arrays) -------------------------

def create_clf_unicycle_position_controller(linear_velocity_gain: float = 0.8, angular_velocity_gain: float = 3.0):
    fleet = FleetSim(ROBOTARIUM)
    kv, kw = linear_velocity_gain, angular_velocity_gain

    def controller(states: np.ndarray, positions: np.ndarray) -> np.ndarray:
        dxu = fleet.clf(np.asarray(states, float).T[None], np.asarray(positions, float)[:2].T[None])[0].T
        return dxu * np.array([[kv / fleet.c.clf_linear_gain], [kw / fleet.c.clf_angular_gain]])

    return controller


def create_unicycle_barrier_certificate_with_boundary(barrier_gain: float = 100, safety_radius: float = 0.12,
                                                      projection_distance: float = 0.05, magnitude_limit: float = 0.2,
                                                      boundary_points=np.array([-1.6, 1.6, -1.0, 1.0])):
    from dataclasses import replace

    c = replace(ROBOTARIUM, barrier_gain=float(barrier_gain), safety_radius=float(safety_radius + projection_distance),
                projection_distance=float(projection_distance), magnitude_limit=float(magnitude_limit),
                arena=tuple(float(b) for b in boundary_points))
    fleet = FleetSim(c)

    def certificate(dxu: np.ndarray, x: np.ndarray) -> np.ndarray:
        out, _ = fleet.barrier(np.asarray(x, float).T[None], np.asarray(dxu, float).T[None])
        return out[0].T

    return certificate


def create_si_to_uni_mapping(projection_distance: float = 0.05, angular_velocity_limit: float = np.pi):
    l = projection_distance

    def si_to_uni_dyn(dxi: np.ndarray, poses: np.ndarray) -> np.ndarray:
        c, s = np.cos(poses[2]), np.sin(poses[2])
        v = c * dxi[0] + s * dxi[1]
        w = np.clip((-s * dxi[0] + c * dxi[1]) / l, -angular_velocity_limit, angular_velocity_limit)
        return np.vstack([v, w])

    def uni_to_si_states(poses: np.ndarray) -> np.ndarray:
        return poses[:2] + l * np.vstack([np.cos(poses[2]), np.sin(poses[2])])

    return si_to_uni_dyn, uni_to_si_states


def create_si_to_uni_dynamics_with_backwards_motion(linear_velocity_gain: float = 1, angular_velocity_limit: float = np.pi):
    def si_to_uni_dyn(dxi: np.ndarray, poses: np.ndarray) -> np.ndarray:
        c, s = np.cos(poses[2]), np.sin(poses[2])
        dxu = np.vstack([linear_velocity_gain * (c * dxi[0] + s * dxi[1]),
                         angular_velocity_limit * np.arctan2(-s * dxi[0] + c * dxi[1], c * dxi[0] + s * dxi[1]) / (np.pi / 2)])
        backwards = dxu[0] < 0
        dxu[1, backwards] = -dxu[1, backwards]
        return dxu

    return si_to_uni_dyn


def generate_initial_conditions(n: int, spacing: float = 0.3, width: float = 3.0, height: float = 1.8,
                                rng: np.random.Generator | None = None) -> np.ndarray:
    """Random 3 x N poses with pairwise spacing >= ``spacing`` (classic helper's contract)."""
    rng = np.random.default_rng() if rng is None else rng
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform([-width / 2, -height / 2], [width / 2, height / 2])
        if all(np.hypot(*(p - q)) >= spacing for q in pts):
            pts.append(p)
    return np.vstack([np.array(pts).T, rng.uniform(-np.pi, np.pi, size=n)])


def at_position(states: np.ndarray, points: np.ndarray, position_error: float = 0.02) -> np.ndarray:
    return np.flatnonzero(np.linalg.norm(states[:2] - points[:2], axis=0) <= position_error)


def at_pose(states: np.ndarray, poses: np.ndarray, position_error: float = 0.05, rotation_error: float = 0.2) -> np.ndarray:
    d_rot = np.abs(np.arctan2(np.sin(states[2] - poses[2]), np.cos(states[2] - poses[2])))
    return np.flatnonzero((np.linalg.norm(states[:2] - poses[:2], axis=0) <= position_error) & (d_rot <= rotation_error))
