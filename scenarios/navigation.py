"""Navigation: N robots drive to random goals through the CLF controller and the barrier filter.

Batched over E environments. One RL step = ``substeps`` simulator iterations (30 by default, one
second at 30 Hz) toward a waypoint chosen by a discrete action. See docs/scenarios.md for the
observation layout, the reward terms and the autoreset rule.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from fleetbench.common import ConfigError, need

from .actions import ACTION_NAMES, ACTIONS, NUM_ACTIONS
from .base import (ENERGY_TERMS, SAFETY_LAYER_TERMS, TASK_TERM, Scenario, ScenarioSpec, StepResult, spaced_points,
                   state_problem)
from .cbf import qp_rows
from .energy.battery import BATTERY_DRAINS, BATTERY_SOURCES, MASK_MODES, Battery, full_step_use
from .energy.predictor import ENERGY_METHODS
from .fleet import CERTIFICATES, FleetSim, IterationStats, robotarium_constants
from .policies import GoToGoal
from .registry import register_family

#: Effective capacity (J) behind ``b`` per ``battery_drain``, each calibrated in docs/energy.md 4: the mission
#: battery's motion budget, and the total-draw battery (a clock) of earlier fleetbench versions.
CAPACITY_J = {"motion": 42.0, "total": 122.0}

__all__ = ["NavigationConfig", "NavigationEnv", "ENV_VERSION"]

#: The environment's version: what its episodes mean (recorded in every run's config.json). 2: robots
#: park at their goals, success needs every robot parked and none lost, a lost robot's terms are
#: frozen and it stops where it is, the terminated state's per-step terms are reported
#: (``info["absorbing_terms"]``), collisions by the physical rule, the physical certificate, and
#: parked, lost and reserve-held robots are static obstacles in the barrier. 1: everything before
#: (results/standard). docs/scenarios.md, "Episode rules".
ENV_VERSION = 2

REWARD_TERMS = (TASK_TERM,) + ENERGY_TERMS + SAFETY_LAYER_TERMS
EPISODE_METRICS = ("goal_completion", "goal_reached_ever", "depletion_rate", "mean_battery", "battery_variance",
                   "readiness", "energy_used", "length", "collisions", "boundary_violations", "solver_fallbacks",
                   "solver_brakes", "mask_interventions", "mask_restricted", "cost")
HEADLINE_METRICS = ("goal_completion", "depletion_rate", "mean_battery", "battery_variance", "readiness")


def navigation_spec(config: "NavigationConfig", env_version: int = ENV_VERSION) -> ScenarioSpec:
    """The navigation layout by name (docs/scenarios.md): per-agent observation, then the
    agent-specific critic state = that observation + the fleet's poses, goal offsets and velocities
    + a one-hot agent id + the fraction of the horizon left (survival bonuses make the return
    depend on it, and under motion-driven drain nothing else in the state encodes it)."""
    n = config.num_agents
    own = (("pose", 3), ("goal_offset", 2), ("battery", 1), ("fleet_battery", n))
    return ScenarioSpec(num_agents=n, horizon=config.horizon, actions=ACTION_NAMES, obs_fields=own,
                        state_fields=own + (("fleet_poses", 3 * n), ("fleet_goal_offsets", 2 * n),
                                            ("fleet_velocities", 2 * n), ("agent_id", n),
                                            ("time_left", 1)),
                        reward_terms=REWARD_TERMS, episode_metrics=EPISODE_METRICS,
                        headline_metrics=HEADLINE_METRICS, energy_fields=("battery", "fleet_battery"),
                        env_version=env_version)


@dataclass(frozen=True)
class NavigationConfig:
    """Every default of the navigation scenario, once. Units: metres, RL steps, battery fraction."""

    num_agents: int = 7
    horizon: int = 100  # RL steps before truncation
    substeps: int = 30  # simulator iterations per RL step
    filter_every: int = 1  # recompute CLF+barrier every k iterations (1 = testbed fidelity)
    goal_radius: float = 0.1
    step_size: float = 0.2  # waypoint displacement per action
    waypoint_inset: float = 0.1  # waypoints are clipped this far inside the arena
    spawn_half_extent: tuple[float, float] = (1.25, 0.75)  # starts and goals in a 2.5 x 1.5 m box
    min_spacing: float = 0.3  # between any two of the 2N start/goal points (fits N = 14)
    initial_battery: float = 1.0
    initial_battery_spread: float = 0.0  # > 0: initial batteries uniform in [b0 - spread, b0] per episode
    qp_method: str = "auto"  # "auto" (fast exact path) or "clarabel" (one Clarabel solve per env per iteration)
    certificate: str = "physical"  # barrier certificate (fleet.CERTIFICATES): "physical" (implies centres >= 0.11 m) | "classic"
    # battery-aware barrier: a robot the mask holds at its reserve (only null allowed) is a static
    # obstacle in the barrier QP, so teammates cannot push it into depletion (docs/energy.md 6)
    protect_reserve: bool = True
    # --- energy (docs/energy.md) ---
    battery: str = "predictor"  # what drains the battery: "predictor" | "measured" (physics + noise) | "off"
    battery_drain: str = "motion"  # "motion": power above the idle draw (default) | "total": all of it (a clock)
    capacity_J: float | None = None  # effective capacity; None = the calibrated CAPACITY_J of battery_drain
    capacity_spread: float = 0.0  # > 0: per-robot capacities uniform in [1 - s, 1 + s] x capacity_J (heterogeneous fleet)
    energy_cost_multiplier: float = 0.4  # paper Table 1
    b_crit: float = 0.15  # below this a robot is depleted (lost)
    b_mask: float = 0.155  # threshold fallback: no movement below this
    mask: str = "off"  # safety mask: "off" | "threshold" | "paper" | "invariant"
    predictor_weights: str = ""  # path to predictor weights (.npz); empty = the shipped GTernal predictor
    energy_method: str = "auto"  # predictor: "auto"/"kernel" (compiled, batch-invariant) | "blas" | "numpy" (reference)
    term_units: str = "normalised"  # energy/balance reward terms: "normalised" (docs/energy.md 5) | "raw" (battery fraction)

    capacity: float = field(init=False)  # resolved: capacity_J, or the calibrated value for battery_drain

    def __post_init__(self):
        object.__setattr__(self, "capacity", CAPACITY_J.get(self.battery_drain, 0.0)
                           if self.capacity_J is None else self.capacity_J)

    def validate(self) -> None:
        need(self, self.num_agents >= 1, "num_agents", ">= 1")
        # an episode is a rollout's worth of memory and time: 100,000 steps is 1,000x the paper's 100
        need(self, 1 <= self.horizon <= 100_000, "horizon", "in [1, 100000] (1,000 times the paper's 100 steps)")
        # each substep re-runs the controller and the barrier filter: 100 is 10x the paper's 10
        need(self, 1 <= self.substeps <= 100, "substeps", "in [1, 100] (10 times the paper's 10 per step)")
        need(self, 1 <= self.filter_every <= self.substeps, "filter_every", "in [1, substeps]")
        need(self, 0 < self.goal_radius <= 1.0, "goal_radius", "in (0, 1] (metres)")
        need(self, 0 < self.step_size <= 1.0, "step_size", "in (0, 1] (metres)")
        need(self, 0 <= self.waypoint_inset < 1.0, "waypoint_inset", "in [0, 1)")
        need(self, len(self.spawn_half_extent) == 2 and 0 < self.spawn_half_extent[0] <= 1.5
             and 0 < self.spawn_half_extent[1] <= 0.9, "spawn_half_extent", "(hx, hy) with 0 < hx <= 1.5, 0 < hy <= 0.9")
        need(self, self.min_spacing >= 0.25, "min_spacing", ">= 0.25 (barrier-safe starts)")
        need(self, 0.02 <= self.initial_battery <= 1.0, "initial_battery", "in [0.02, 1]")
        need(self, self.qp_method in ("auto", "clarabel"), "qp_method", "'auto' or 'clarabel'")
        need(self, self.certificate in CERTIFICATES, "certificate", f"one of {', '.join(CERTIFICATES)}")
        need(self, 0 <= self.initial_battery_spread < self.initial_battery, "initial_battery_spread", "in [0, initial_battery)")
        need(self, self.energy_method in ENERGY_METHODS, "energy_method", f"one of {', '.join(ENERGY_METHODS)}")
        need(self, self.term_units in ("normalised", "raw"), "term_units", "'normalised' or 'raw'")
        need(self, self.battery in BATTERY_SOURCES, "battery", f"one of {', '.join(BATTERY_SOURCES)}")
        need(self, self.battery_drain in BATTERY_DRAINS, "battery_drain", f"one of {', '.join(BATTERY_DRAINS)}")
        need(self, self.capacity_J is None or self.capacity_J > 0, "capacity_J", "> 0 (or None: calibrated)")
        need(self, 0 <= self.capacity_spread < 1, "capacity_spread", "in [0, 1)")
        need(self, self.energy_cost_multiplier > 0, "energy_cost_multiplier", "> 0")
        need(self, 0.01 <= self.b_crit <= self.initial_battery - self.initial_battery_spread - 0.01, "b_crit",
             "in [0.01, initial_battery - initial_battery_spread - 0.01] (every robot starts above it)")
        need(self, self.b_crit <= self.b_mask < 1, "b_mask", f">= b_crit ({self.b_crit}) and < 1")
        need(self, self.mask in MASK_MODES, "mask", f"one of {', '.join(MASK_MODES)}")
        need(self, self.mask == "off" or self.battery != "off", "mask", "'off' when battery = 'off'")
        # can 2N points with this spacing be placed? (random sequential addition jams near 0.547)
        hx, hy = self.spawn_half_extent
        area = (2 * hx + self.min_spacing) * (2 * hy + self.min_spacing)
        capacity = 0.5 * area / (np.pi * (self.min_spacing / 2) ** 2)
        if 2 * self.num_agents > capacity:
            raise ConfigError(f"min_spacing: {self.min_spacing} m leaves room for about {int(capacity)} "
                              f"start/goal points in the spawn box, {2 * self.num_agents} needed")


_PREDICTORS: dict[str, Any] = {}


def _predictor(path: str):
    """Load (once per process) the numpy predictor the battery runs on."""
    if path not in _PREDICTORS:
        from .energy.predictor import SHIPPED_WEIGHTS, load_numpy_predictor

        _PREDICTORS[path] = load_numpy_predictor(path or SHIPPED_WEIGHTS)
    return _PREDICTORS[path]


@register_family("navigation", NavigationConfig)
class NavigationEnv(Scenario):
    """Batched navigation environment. ``reset()`` and ``step(actions [E, N])`` return :class:`StepResult`."""

    env_version = ENV_VERSION

    def __init__(self, config: NavigationConfig, num_envs: int = 1, seed: int | Sequence[int] = 0,
                 name: str = "navigation"):
        super().__init__(config, num_envs, seed, name)
        self.fleet = FleetSim(robotarium_constants(config.certificate), qp_method=config.qp_method)
        c = self.fleet.c
        ins = config.waypoint_inset
        self.waypoint_box = (np.array([c.arena[0] + ins, c.arena[2] + ins]), np.array([c.arena[1] - ins, c.arena[3] - ins]))
        self.spec = navigation_spec(config, self.env_version)
        self.obs_dim, self.state_dim = self.spec.obs_dim, self.spec.state_dim
        e, n = num_envs, self.num_agents
        self.poses = np.zeros((e, n, 3))
        self.goals = np.zeros((e, n, 2))
        self._battery = None
        self._energy_unit = self._balance_unit = 1.0  # "raw" terms
        if config.battery != "off":
            pred = _predictor(config.predictor_weights)
            self._battery = Battery(config, e, n, pred, self.fleet, self._rngs)
            if config.term_units == "normalised":
                k = config.energy_cost_multiplier * 1e-3 * c.time_step / config.capacity
                self._energy_unit = full_step_use(pred, config.substeps, k, self._battery.idle_mW
                                                  if config.battery_drain == "motion" else 0.0)
                self._balance_unit = (config.initial_battery - config.b_crit) ** 2 / 12.0
        self._const_battery = np.full((e, n), config.initial_battery)
        self.mask_now = np.ones((e, n, NUM_ACTIONS), dtype=bool)
        self.safety_mask_now = self.mask_now.copy()  # the battery mask alone (before parking)
        self.lost = np.zeros((e, n), dtype=bool)
        self.parked = np.zeros((e, n), dtype=bool)  # arrived: held at the goal for the rest of the episode
        self.reached = np.zeros((e, n), dtype=bool)  # parked at some point (a parked robot may still be lost)
        self.lost_dist = np.zeros((e, n))  # distance to the goal when lost (its frozen task term)
        self.velocities = np.zeros((e, n, 2))  # last applied (v, w)
        self.t = np.zeros(e, dtype=np.int64)
        self._ep = IterationStats.zeros(e)  # per-episode counters
        self._interventions = np.zeros(e, dtype=np.int64)  # per episode: moves the battery mask turned into null
        self._restricted = np.zeros(e, dtype=np.int64)  # per episode: robot-steps the battery mask removed a move
        self._battery_start = np.zeros((e, n))  # each robot's battery when its episode began (energy_used)
        self._needs_reset = True

    # --- sampling -------------------------------------------------------------------------------
    def sample_layout(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """2N points with pairwise spacing >= min_spacing by greedy acceptance of random candidates."""
        n = self.num_agents
        hx, hy = self.config.spawn_half_extent
        while True:
            pts = spaced_points(rng.uniform([-hx, -hy], [hx, hy], size=(64 * 2 * n, 2)), 2 * n, self.config.min_spacing)
            if pts is not None:
                theta = rng.uniform(-np.pi, np.pi, size=n)
                return pts[:n], pts[n:], theta

    def _reset_envs(self, idx: np.ndarray) -> None:
        for e in idx:
            starts, goals, theta = self.sample_layout(self._rngs[e])
            self.poses[e, :, :2] = starts
            self.poses[e, :, 2] = theta
            self.goals[e] = goals
        if self._battery is not None:
            self._battery.reset(idx, self._rngs)
        self.lost[idx] = False
        self.lost_dist[idx] = 0.0
        self.velocities[idx] = 0.0
        self.t[idx] = 0
        for arr in (self._ep.collisions, self._ep.boundary_violations, self._ep.solver_fallbacks,
                    self._ep.solver_brakes):
            arr[idx] = 0
        self._interventions[idx] = 0
        self._restricted[idx] = 0
        self._battery_start[idx] = self.battery[idx]
        self.parked[idx] = self._at_goal()[idx]
        self.reached[idx] = self.parked[idx]

    # --- observation ------------------------------------------------------------------------
    def _at_goal(self) -> np.ndarray:
        d = self.goals - self.poses[..., :2]
        return np.sum(d * d, axis=-1) <= self.config.goal_radius ** 2

    def _observe(self) -> tuple[np.ndarray, np.ndarray]:
        e, n = self.num_envs, self.num_agents
        disp = self.goals - self.poses[..., :2]  # [E, N, 2]
        fleet_b = np.broadcast_to(self.battery[:, None, :], (e, n, n))
        obs = np.concatenate([self.poses, disp, self.battery[..., None], fleet_b], axis=-1)
        glob = np.concatenate([self.poses.reshape(e, 3 * n), disp.reshape(e, 2 * n),
                               self.velocities.reshape(e, 2 * n)], axis=-1)  # [E, 7N]
        # time_left: with per-step survival bonuses and truncation at the horizon the return depends
        # on the steps left, which the battery no longer encodes once its drain is driven by motion
        time_left = np.broadcast_to((1.0 - self.t / self.config.horizon)[:, None, None], (e, n, 1))
        state = np.concatenate([obs, np.broadcast_to(glob[:, None, :], (e, n, 7 * n)),
                                np.broadcast_to(np.eye(n), (e, n, n)), time_left], axis=-1)
        return obs.astype(np.float32), state.astype(np.float32)

    @property
    def battery(self) -> np.ndarray:
        """Battery fraction per robot [E, N] (constant when ``battery="off"``)."""
        return self._battery.level if self._battery is not None else self._const_battery

    def scripted_policy(self, seed: int = 0):
        """The scripted go-to-goal with paths around parked robots (scenarios/policies.py): the
        intended strategy of the reward audit and the teacher of an imitation warm start."""
        return GoToGoal(seed=seed, plan=True)

    def candidate_waypoints(self) -> np.ndarray:
        """The waypoint each action would set, [E, N, 5, 2]."""
        return np.clip(self.poses[..., None, :2] + self.config.step_size * ACTIONS, *self.waypoint_box)

    def safety_mask(self) -> np.ndarray:
        """[E, N, 5] the battery mask alone, under the scenario's mask mode (null is always allowed)."""
        if self._battery is None or self.config.mask == "off":
            return np.ones((self.num_envs, self.num_agents, NUM_ACTIONS), dtype=bool)
        return self._battery.mask(self.poses, self.candidate_waypoints(), self.lost, self.t)

    def reserve_mask(self, mode: str = "paper", floor: float | None = None, only: np.ndarray | None = None) -> np.ndarray:
        """[E, N, 5] the battery mask a scripted policy asks for itself, whatever the scenario
        enforces: ``mode`` "paper" at ``floor`` (default b_mask) allows a move only if the predictor
        says the move and its settling step keep the battery above the floor (the reserve-keeping
        script, scenarios/policies.py). All True without a battery."""
        if self._battery is None:
            return np.ones((self.num_envs, self.num_agents, NUM_ACTIONS), dtype=bool)
        return self._battery.mask(self.poses, self.candidate_waypoints(), self.lost, self.t, mode=mode,
                                  floor=self.config.b_mask if floor is None else floor, only=only)

    def action_mask(self) -> np.ndarray:
        """[E, N, 5] allowed actions: the battery mask, and only null for parked and lost robots."""
        self.safety_mask_now = self.safety_mask()
        mask = self.safety_mask_now.copy()
        mask[..., 1:] &= ~(self.parked | self.lost)[..., None]
        return mask

    def _result(self, terms, cost, terminated, truncated, info) -> StepResult:
        obs, state = self._observe()
        self.mask_now = self.action_mask()
        return StepResult(obs, state, self.mask_now, terms, cost, terminated, truncated, info)

    def held(self, actions: np.ndarray | None = None) -> np.ndarray:
        """[E, N] robots held still in the barrier QP this step: parked robots, lost ones (a spent
        battery stops the robot where it is) and (``protect_reserve``) the ones at their reserve:
        with a mask, those it leaves only null; without one, those that stand still (``actions``
        null) where the reserve check (``reserve_mask``) allows them no move, so that a policy
        that keeps its own reserve is not pushed into depletion either."""
        held = self.parked | self.lost
        if self.config.protect_reserve and self._battery is not None:
            if self.config.mask != "off":
                held = held | ~self.safety_mask_now[..., 1:].any(axis=-1)
            elif actions is not None and np.any(still := (actions == 0) & ~held):
                held = held | (still & ~self.reserve_mask(only=still)[..., 1:].any(axis=-1))
        return held

    # --- API ----------------------------------------------------------------------------------
    def reset(self, seed: int | Sequence[int] | None = None) -> StepResult:
        if seed is not None:
            self.seed_all(seed)
        self._reset_envs(np.arange(self.num_envs))
        self._needs_reset = False
        e, n = self.num_envs, self.num_agents
        zeros = np.zeros((e, n))
        terms = {k: zeros.copy() for k in self.reward_term_names}
        return self._result(terms, zeros.copy(), np.zeros(e, bool), np.zeros(e, bool), {})

    # --- exact resume ----------------------------------------------------------------------------
    _STATE = ("poses", "goals", "lost", "parked", "reached", "lost_dist", "velocities", "t", "mask_now",
              "safety_mask_now", "_interventions", "_restricted", "_battery_start")

    def get_state(self) -> dict:
        """Everything that evolves: arrays, episode counters, every env's RNG, the battery."""
        st = {k: getattr(self, k).copy() for k in self._STATE}
        st["episode_counters"] = {k: getattr(self._ep, k).copy() for k in vars(self._ep)}
        st["rngs"] = [r.bit_generator.state for r in self._rngs]
        st["env_seeds"] = list(self.env_seeds)
        st["battery"] = self._battery.get_state() if self._battery is not None else None
        st["shape"] = (self.num_envs, self.num_agents)
        return st

    def set_state(self, st: dict) -> None:
        """Restore ``get_state()``; a state of another structure is the one-line error, nothing set."""
        shape = st.get("shape") if isinstance(st, dict) else None
        if not isinstance(shape, (list, tuple)) or len(shape) != 2:
            raise ConfigError("env state: must be a mapping saved by get_state() (with its [E, N] shape)")
        if tuple(shape) != (self.num_envs, self.num_agents):
            raise ConfigError(f"env state: saved for [E, N] = {list(shape)}, this env is "
                              f"{[self.num_envs, self.num_agents]}")
        bad = state_problem(self.get_state(), st, "env state", optional=frozenset({"_battery_start", "_restricted"}))
        if bad:
            raise ConfigError(bad)
        for k in self._STATE:
            if k == "_battery_start" and k not in st:  # a checkpoint from before energy_used was recorded:
                continue  # set below from the battery (the episode under way undercounts its energy)
            if k == "_restricted" and k not in st:  # from before mask_restricted: the episode under way undercounts
                self._restricted[:] = 0
                continue
            setattr(self, k, st[k].copy())
        for k, v in st["episode_counters"].items():
            getattr(self._ep, k)[:] = v
        self.env_seeds = list(st["env_seeds"])
        self._rngs = [np.random.default_rng() for _ in st["rngs"]]
        for r, s in zip(self._rngs, st["rngs"]):
            r.bit_generator.state = s
        if self._battery is not None:
            self._battery.set_state(st["battery"])
        if "_battery_start" not in st:
            self._battery_start = self.battery.copy()
        self._needs_reset = False

    def current(self) -> StepResult:
        """The current observation as a result (after ``set_state``), without stepping."""
        obs, state = self._observe()
        e, n = self.num_envs, self.num_agents
        zeros = np.zeros((e, n))
        return StepResult(obs, state, self.mask_now.copy(), {k: zeros.copy() for k in self.reward_term_names},
                          zeros.copy(), np.zeros(e, bool), np.zeros(e, bool), {})

    reward_term_names = REWARD_TERMS

    def _check_actions(self, actions: Any) -> np.ndarray:
        a = np.asarray(actions)
        shape = (self.num_envs, self.num_agents)
        if a.shape != shape:
            raise ConfigError(f"actions: must have shape [E, N] = {list(shape)}, got {list(a.shape)}")
        if not np.issubdtype(a.dtype, np.integer):
            if np.issubdtype(a.dtype, np.floating) and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
                a = a.astype(np.int64)
            else:
                raise ConfigError(f"actions: must be integers in [0, {NUM_ACTIONS}), got dtype {a.dtype}")
        if a.size and (a.min() < 0 or a.max() >= NUM_ACTIONS):
            raise ConfigError(f"actions: must be integers in [0, {NUM_ACTIONS}), got values in [{a.min()}, {a.max()}]")
        return a

    def waypoints_for(self, actions: np.ndarray) -> np.ndarray:
        """Waypoint per robot [E, N, 2]: position + step * direction, clipped inside the arena.

        Parked and lost robots only get null (``action_mask``): they hold where they are.
        """
        return np.clip(self.poses[..., :2] + self.config.step_size * ACTIONS[actions], *self.waypoint_box)

    def step(self, actions: Any) -> StepResult:
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        a = self._check_actions(actions)
        e = self.num_envs
        # The safety layer enforces its own mask: a masked move becomes null. Moves the battery mask
        # refused are its interventions (counted); a parked or lost robot's action is ignored.
        # The masking arms' counterpart (they never send a refused move): the robot-steps at which
        # the battery mask removed a move from an acting robot's choice.
        overridden = ~np.take_along_axis(self.mask_now, a[..., None], axis=-1)[..., 0]
        acting = ~(self.parked | self.lost)
        intervened = overridden & acting
        self._restricted += (~self.safety_mask_now[..., 1:].all(axis=-1) & acting).sum(axis=1)
        if overridden.any():
            a = np.where(overridden, 0, a)
        wp = self.waypoints_for(a)
        hold = self.held(a)
        hold = hold if hold.any() else None
        lost_before = self.lost.copy()
        stats = IterationStats.zeros(e)
        # the barrier QP's warm start spans this step's iterations only: it is not env state, so a
        # resumed run (which restores the state between steps) repeats the same arithmetic
        qp_warm = np.zeros((e, qp_rows(self.num_agents)), dtype=np.uint8)
        bat = self._battery
        normals = None
        if bat is not None:
            bat.step_use[:] = 0.0
            level_before = bat.level.copy() if lost_before.any() else None
            if self.config.battery == "measured":  # per-env streams keep batched == separate runs
                normals = np.concatenate([r.standard_normal((self.config.substeps, 2, self.num_agents))
                                          for r in self._rngs], axis=2)
        x, y, th = (np.ascontiguousarray(self.poses[..., k]) for k in range(3))
        wx, wy = np.ascontiguousarray(wp[..., 0]), np.ascontiguousarray(wp[..., 1])
        last = None
        fe, sub = self.config.filter_every, self.config.substeps
        # "predictor" battery: the commands are collected and the predictor runs once after the loop
        # (the battery cannot change the motion within a step; depletion is checked at its end)
        batch = bat is not None and normals is None
        if batch:
            vs, ws = np.empty((sub, e, self.num_agents)), np.empty((sub, e, self.num_agents))
        for k in range(sub):
            x, y, th, v, w = self.fleet.iterate(x, y, th, wx, wy, stats, None if k % fe == 0 else last, qp_warm, hold)
            last = (v, w)
            if batch:
                vs[k], ws[k] = v, w
            elif bat is not None:
                bat.iterate(v, w, normals[k])
        if batch:
            bat.run(vs, ws)
        if bat is not None and level_before is not None:  # a lost robot's battery is spent: frozen, no drain
            bat.level[lost_before] = level_before[lost_before]
            bat.step_use[lost_before] = 0.0
        self.poses = np.stack([x, y, th], axis=-1)
        self.velocities = np.stack([v, w], axis=-1)
        self.t += 1
        for name in ("collisions", "boundary_violations", "solver_fallbacks", "solver_brakes"):
            getattr(self._ep, name)[:] += getattr(stats, name)
        self._interventions += intervened.sum(axis=1)

        cfg = self.config
        b = self.battery
        np.maximum(b, 0.0, out=b)
        depleted = (b < cfg.b_crit) & ~self.lost  # depletion events of this step
        dist = np.sqrt(np.sum((self.goals - self.poses[..., :2]) ** 2, axis=-1))
        self.lost_dist = np.where(depleted, dist, self.lost_dist)
        self.lost |= depleted
        arrived = (dist * dist <= cfg.goal_radius ** 2) & ~self.parked & ~self.lost
        self.parked |= arrived  # from the next step on: only null, a static obstacle in the barrier
        self.reached |= arrived
        terms = self.reward_terms({"dist": dist, "depleted": depleted, "intervened": intervened})
        cost = depleted.astype(np.float64)
        # success: every robot parked and none lost; an episode with a lost robot runs to the horizon
        terminated = np.all(self.parked, axis=1) & ~np.any(self.lost, axis=1)
        truncated = (self.t >= self.config.horizon) & ~terminated
        done = terminated | truncated
        info: dict[str, Any] = {
            "collisions": stats.collisions, "boundary_violations": stats.boundary_violations,
            "solver_fallbacks": stats.solver_fallbacks, "solver_brakes": stats.solver_brakes,
            "done": done, "depletion_events": depleted.sum(axis=1), "lost": self.lost.copy(),
            "parked": self.parked.copy(), "mask_overrides": intervened.sum(axis=1),
        }
        if terminated.any():  # valid where terminated (docs/scenarios.md, "Episode rules")
            info["absorbing_terms"] = self.absorbing_terms(terms)
        if done.any():
            info["final_obs"], info["final_state"] = self._observe()
            info["final_action_mask"] = self.action_mask()
            info["final_poses"], info["final_battery"] = self.poses.copy(), self.battery.copy()
            info["episode"] = self.episode_metrics(done)
            self._reset_envs(np.flatnonzero(done))
        return self._result(terms, cost, terminated, truncated, info)

    def reward_terms(self, events: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The step's unweighted terms [E, N] from its events: ``dist`` to the goal, ``depleted``
        (this step's depletion events) and ``intervened`` (moves the battery mask replaced)."""
        cfg, b, bat = self.config, self.battery, self._battery
        e, n = self.num_envs, self.num_agents
        # A parked robot has done its task (0); a lost robot keeps paying its distance when lost.
        task = np.where(self.lost, -self.lost_dist, np.where(self.parked, 0.0, -events["dist"]))
        return {
            "task": task,
            "energy": -(bat.step_use / self._energy_unit if bat is not None else np.zeros((e, n))),
            "balance": np.broadcast_to(-b.var(axis=1, keepdims=True) / self._balance_unit, (e, n)).copy(),
            "safety": (b > cfg.b_crit).astype(np.float64),
            "ready": (b > cfg.b_mask).astype(np.float64),
            "deplete": -events["depleted"].astype(np.float64),
            "intervene": -events["intervened"].astype(np.float64),  # the battery mask replaced this robot's move
        }

    def absorbing_terms(self, terms: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """What the terminated state pays per step to the horizon: every robot parked, nothing
        moves, no event, so only the battery's state terms keep paying."""
        zeros = np.zeros((self.num_envs, self.num_agents))
        return {k: terms[k] if k in ("balance", "safety", "ready") else zeros for k in terms}

    def episode_metrics(self, done: np.ndarray) -> dict[str, np.ndarray]:
        """Metrics of the episodes that just ended (paper 3.8), [E] arrays, valid where ``done``."""
        b = self.battery
        return {
            # parked at the end and not lost: a robot cannot touch its goal and leave (parked robots hold)
            "goal_completion": np.mean(self.parked & ~self.lost, axis=1),
            "goal_reached_ever": np.mean(self.reached, axis=1),  # parked at some point, lost later or not
            "depletion_rate": np.mean(self.lost, axis=1),
            "mean_battery": b.mean(axis=1),
            "battery_variance": b.var(axis=1),
            "readiness": np.mean(b > self.config.b_mask, axis=1),
            # battery used per robot (fraction of capacity): energy per goal reached is this over
            # goal_completion, a ratio of episode means (analysis), never a division by zero goals
            "energy_used": np.mean(self._battery_start - b, axis=1),
            "length": self.t.copy(),
            "collisions": self._ep.collisions.copy(),
            "boundary_violations": self._ep.boundary_violations.copy(),
            "solver_fallbacks": self._ep.solver_fallbacks.copy(),
            "solver_brakes": self._ep.solver_brakes.copy(),
            "mask_interventions": self._interventions.copy(),
            "mask_restricted": self._restricted.copy(),
            "cost": self.lost.sum(axis=1).astype(np.float64),  # depletion events (a robot depletes once)
            "done": done.copy(),
        }
