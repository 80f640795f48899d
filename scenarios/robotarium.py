"""A Robotarium-compatible facade on fleetbench's simulator (the classic ``rps`` testbed interface).

A testbed script written as::

    r = Robotarium(number_of_robots=N, show_figure=False, initial_conditions=x0, sim_in_real_time=False)
    for _ in range(T):
        x = r.get_poses()                      # 3 x N
        dxu = ...                              # 2 x N unicycle command (v, w)
        r.set_velocities(np.arange(N), dxu)
        r.step()
    r.call_at_scripts_end()

runs unchanged on it, and behaves as it does on the official classic simulator (the ``Robotarium``
docstring lists the one documented difference). The utilities the testbed ships (CLF controller,
barrier certificates, SI/unicycle maps, ``at_pose``/``at_position``) are provided below with the
classic factory names, backed by the batched implementations in ``fleet.py`` and ``cbf.py``.
"""

from __future__ import annotations

import math

import numpy as np

from .fleet import ROBOTARIUM, FleetSim, IterationStats
from .registry import ConfigError

__all__ = ["Robotarium", "create_clf_unicycle_position_controller",
           "create_unicycle_barrier_certificate_with_boundary", "create_si_to_uni_mapping",
           "create_si_to_uni_dynamics_with_backwards_motion", "generate_initial_conditions", "at_pose", "at_position"]


class Robotarium:
    """The classic testbed object, backed by :class:`~scenarios.fleet.FleetSim` with E = 1.

    It behaves as the official classic simulator (``robotarium-python-simulator`` 0.0.0, package
    ``rps``) does, checked function by function in ``tests/test_official_rps.py``:
    ``get_poses`` returns the live pose array (``step`` updates it in place) and may be called once
    per ``step``; ``set_velocities`` clips v and w component-wise to the testbed's limits in place
    and ignores ``ids``; ``step`` counts boundary, collision and actuator-limit errors by the
    official rules before it integrates; ``call_at_scripts_end`` prints the official debug output
    (real-time estimate and error counts). One documented difference: ``step`` then saturates each
    wheel at 12.5 rad/s, as fleetbench's simulator and the robots' firmware do, where the official
    simulator integrates the over-limit command and only flags it (docs/deploy.md). A script that
    saturates its own wheel commands, as the exported one does, moves identically on both.
    """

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
        c = ROBOTARIUM
        self.time_step = c.time_step
        a = c.arena
        self.boundaries = [a[0], a[2], a[1] - a[0], a[3] - a[2]]  # x, y, width, height (classic layout)
        self.robot_diameter = 0.11  # the official simulator's collision rule: centres within a diameter
        self.max_linear_velocity = c.max_linear_velocity
        self.max_angular_velocity = 2 * (c.wheel_radius / self.robot_diameter) * (c.max_linear_velocity / c.wheel_radius)
        self.max_wheel_velocity = c.max_wheel_speed
        self._fleet = FleetSim(c)
        self.poses = x0.copy()
        self.poses[2] = np.arctan2(np.sin(x0[2]), np.cos(x0[2]))
        self.velocities = np.zeros((2, self.number_of_robots))
        self._stats = IterationStats.zeros(1)
        self._errors: dict = {}
        self._poses_read = False
        self.iterations = 0

    def get_poses(self) -> np.ndarray:
        assert not self._poses_read, "Can only call get_poses() once per call of step()."
        self._poses_read = True
        return self.poses

    def set_velocities(self, ids, velocities: np.ndarray) -> None:
        v = velocities  # clipped in place, as the official simulator does
        big = np.abs(v[0]) > self.max_linear_velocity
        v[0, big] = self.max_linear_velocity * np.sign(v[0, big])
        big = np.abs(v[1]) > self.max_angular_velocity
        v[1, big] = self.max_angular_velocity * np.sign(v[1, big])
        self.velocities = v

    def step(self) -> None:
        assert self._poses_read, "Make sure to call get_poses before calling step() again."
        self._poses_read = False
        self._validate()
        self.iterations += 1
        dxu = self._fleet.clip_wheels(np.asarray(self.velocities, dtype=np.float64).T[None])  # [1, N, 2]
        poses = self._fleet.integrate(self.poses.T[None], dxu)
        self._stats.collisions += self._fleet.collisions(poses)
        self._stats.boundary_violations += self._fleet.boundary_violations(poses)
        self.poses[:] = poses[0].T

    def _validate(self) -> None:
        """The official error counts: robot-iterations outside the arena, colliding pairs (centres
        within a diameter) and iterations with a wheel command over its limit."""
        p, b, e = self.poses, self.boundaries, self._errors
        out = int(np.sum((p[0] < b[0]) | (p[0] > b[0] + b[2]) | (p[1] < b[1]) | (p[1] > b[1] + b[3])))
        i, j = np.triu_indices(self.number_of_robots, 1)
        hits = int(np.sum(np.linalg.norm(p[:2, i] - p[:2, j], axis=0) <= self.robot_diameter))
        r, l = ROBOTARIUM.wheel_radius, ROBOTARIUM.base_length
        v, w = self.velocities
        wheels = np.abs(np.vstack([(2 * v - l * w) / (2 * r), (2 * v + l * w) / (2 * r)]))
        over = int(np.any(wheels > self.max_wheel_velocity))
        for key, count, text in (("boundary", out, "iteration(s) robots were outside the boundaries."),
                                 ("collision", hits, "iteration(s) where robots collided."),
                                 ("actuator", over, "iteration(s) where the actuator limits were exceeded.")):
            if count:
                e[key] = e.get(key, 0) + count
                e.setdefault(f"{key}_string", text)

    @property
    def errors(self) -> dict[str, int]:
        """fleetbench's own counts after each step (centres closer than 0.11 m; centres outside the
        arena), where the official counts above are taken before it (the pose the step starts from)."""
        return {"collision": int(self._stats.collisions[0]), "boundary": int(self._stats.boundary_violations[0])}

    def call_at_scripts_end(self) -> None:
        """The official debug output, line for line."""
        print("##### DEBUG OUTPUT #####")
        print(f"Your simulation will take approximately {math.ceil(self.iterations * 0.033)} real seconds "
              "when deployed on the Robotarium. \n")
        e = self._errors
        if e:
            if "boundary" in e:
                print(f"\t Simulation had {e['boundary']} {e['boundary_string']}\n")
            if "collision" in e:
                print(f"\t Simulation had {e['collision']} {e['collision_string']}\n")
            if "actuator" in e:
                print(f"\t Simulation had {e['actuator']} {e['actuator_string']}")
        else:
            print("No errors in your simulation! Acceptance of your experiment is likely!")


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


def at_position(states: np.ndarray, points: np.ndarray, position_error: float = 0.02):
    """The official classic ``at_position`` raises ``NameError`` (its size check reads an undefined
    ``poses``); the shim does the same, so a script that works here works there. Check positions in
    the script itself (the exported main.py does)."""
    raise NameError("name 'poses' is not defined")


def at_pose(states: np.ndarray, poses: np.ndarray, position_error: float = 0.05, rotation_error: float = 0.2):
    """As the official one: the tuple ``np.nonzero`` returns (so ``len()`` of it is 1)."""
    d_rot = np.abs(np.arctan2(np.sin(states[2] - poses[2]), np.cos(states[2] - poses[2])))
    return np.nonzero((np.linalg.norm(states[:2] - poses[:2], axis=0) <= position_error) & (d_rot <= rotation_error))
