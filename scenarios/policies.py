"""Scripted reference policies (no learning): used by the demo, the calibration tests and benchmarks."""

from __future__ import annotations

import numpy as np

from .navigation import ACTIONS, NavigationEnv

__all__ = ["GoToGoal", "ReserveKeeping", "random_actions"]


class GoToGoal:
    """Greedy go-to-goal with deadlock breaking; ``policy(env, action_mask) -> [E, N]`` ints.

    Greedy part: the allowed action whose *expected landing point* is closest to the goal. Within
    one RL step the CLF controller covers roughly half of the way to a waypoint (v = 0.8 d decays
    over the 1 s step and the robot turns first), so the landing point is estimated as
    position + step / 2 * direction; aiming at the waypoint itself would stall robots just outside
    the goal radius, where every waypoint overshoots. A robot inside ``hold`` x the goal radius
    stays put (null), so that arrived robots do not wander out again.

    Deadlocks: a robot away from its goal that has not got closer for ``patience`` steps while a
    teammate is within ``near`` metres (the barrier is holding the two apart) takes a sideways
    detour for ``detour_steps`` steps: to the right of its greedy move (``keep_right``, so two
    robots meeting head-on pass each other) or to a random side. Without the teammate condition, a
    robot that spends a step turning toward its next waypoint looks stuck too, and its detour
    sends it away.
    """

    def __init__(self, seed: int = 0, detour_steps: int = 2, patience: int = 2, near: float = 0.45,
                 hold: float = 0.8, keep_right: bool = True, yield_: bool = True):
        self.rng = np.random.default_rng(seed)
        self.detour_steps, self.patience, self.near, self.hold = detour_steps, patience, near, hold
        self.keep_right, self.yield_ = keep_right, yield_
        self._last_d = None
        self._detour = None  # [E, N] action held, 0 = none
        self._left = None  # [E, N] steps left on the detour
        self._idle = None  # [E, N] consecutive steps without progress

    def __call__(self, env: NavigationEnv, action_mask: np.ndarray | None = None) -> np.ndarray:
        e, n = env.num_envs, env.num_agents
        if self._detour is None or self._detour.shape != (e, n):
            self._detour = np.zeros((e, n), dtype=np.int64)
            self._left = np.zeros((e, n), dtype=np.int64)
            self._idle = np.zeros((e, n), dtype=np.int64)
            self._last_d = np.full((e, n), np.inf)
        pos = env.poses[..., :2]  # [E, N, 2]
        land = pos[..., None, :] + 0.5 * env.config.step_size * ACTIONS  # [E, N, 5, 2]
        d = np.sum((land - env.goals[..., None, :]) ** 2, axis=-1)  # [E, N, 5]
        if action_mask is not None:
            d = np.where(action_mask, d, np.inf)
        act = np.argmin(d, axis=-1)
        dist = np.sqrt(np.sum((pos - env.goals) ** 2, -1))  # [E, N]
        act = np.where(dist < self.hold * env.config.goal_radius, 0, act)
        fresh = env.t[:, None] == 0
        gap = np.sqrt(np.sum((pos[:, :, None] - pos[:, None]) ** 2, axis=-1))  # [E, N, N]
        gap[:, np.arange(n), np.arange(n)] = np.inf
        crowded = gap.min(axis=-1) < self.near
        no_progress = (~fresh) & (dist > env.config.goal_radius) & (dist > self._last_d - 0.002)
        self._idle = np.where(no_progress, self._idle + 1, 0)
        stuck = (self._idle >= self.patience) & crowded & (self._left == 0)
        if stuck.any():
            side = self._sideways(act)
            if self.yield_:  # of two stuck neighbours, the higher index waits while the other detours
                nb = gap.argmin(axis=-1)  # [E, N] nearest teammate
                other_busy = np.take_along_axis(dist > env.config.goal_radius, nb, axis=-1)
                side = np.where(other_busy & (nb < np.arange(n)), 0, side)
            self._detour = np.where(stuck, side, self._detour)
            self._left = np.where(stuck, self.detour_steps, self._left)
            self._idle = np.where(stuck, 0, self._idle)
        self._left = np.where(fresh, 0, self._left)
        use = self._left > 0
        if action_mask is not None:
            use &= np.take_along_axis(action_mask, self._detour[..., None], axis=-1)[..., 0]
        act = np.where(use, self._detour, act)
        self._left = np.maximum(self._left - 1, 0)
        self._last_d = dist
        return act

    def _sideways(self, act: np.ndarray) -> np.ndarray:
        """The detour move: sideways relative to the greedy move (up/down <-> left/right)."""
        if self.keep_right:  # to the right of the greedy move, so two robots meeting head-on pass each other
            right = np.array([1, 4, 3, 1, 2])  # null: up; up: right; down: left; left: up; right: down
            return right[act]
        return np.where(np.isin(act, (1, 2)), 3, 1) + self.rng.integers(0, 2, size=act.shape)


class ReserveKeeping(GoToGoal):
    """Go-to-goal that keeps its reserve: a move is taken only if the energy predictor says that
    the move and the settling step after it leave the battery at or above b_mask
    (``env.reserve_mask()``: the paper mask's check at b_mask instead of b_crit). A robot that
    cannot reach its goal on the energy it has drives as far as that allows and stops there, with
    a reserve the barrier's pushes cannot spend (its final battery is in [b_mask, b_mask + one
    step]). The intended strategy of the scarce navigation family (docs/scenarios.md)."""

    def __call__(self, env: NavigationEnv, action_mask: np.ndarray | None = None) -> np.ndarray:
        keep = env.reserve_mask()
        return super().__call__(env, keep if action_mask is None else action_mask & keep)


def random_actions(rng: np.random.Generator, action_mask: np.ndarray) -> np.ndarray:
    """Uniform over the allowed actions of each agent ([E, N] ints); never samples a masked action."""
    u = rng.random(action_mask.shape) * action_mask  # masked entries get 0
    return np.argmax(u + action_mask * 1e-12, axis=-1)
