"""Scripted reference policies (no learning): used by the demo, the calibration tests and benchmarks."""

from __future__ import annotations

import numpy as np

from .actions import ACTIONS
from .base import Scenario

__all__ = ["GoToGoal", "ReserveKeeping", "ParkedPlanner", "random_actions"]


class ParkedPlanner:
    """Shortest paths around parked robots: a distance-to-goal field per robot on a grid.

    Under environment v2 a parked robot is a static obstacle, so at N = 14 a straight line to the
    goal often runs into a parked robot, a pair of them closer than a robot can pass between, or
    one against a wall; greedy moves then push into it for the rest of the episode. The field is
    the shortest-path distance to the robot's goal on an 8-connected grid over the waypoint region,
    entering a node within ``clearance`` of a parked robot's projected point costing ``penalty``
    times more (the certificate keeps projected points 0.18 m apart, so two parked robots closer
    than about 2 x ``clearance`` wall a passage off). Obstacles change only when a robot parks, so
    an env's fields are recomputed (one Dijkstra from all its goals, scipy's csgraph) only then.
    """

    def __init__(self, lo: np.ndarray, hi: np.ndarray, cell: float = 0.05, clearance: float = 0.19,
                 penalty: float = 20.0, projection: float = 0.0):
        self.lo, self.cell, self.clearance, self.penalty = np.asarray(lo, float), cell, clearance, penalty
        self.projection = projection
        self.shape = tuple(int(k) for k in np.floor((np.asarray(hi) - self.lo) / cell + 1e-9) + 1)  # (nx, ny)
        nx, ny = self.shape
        ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        self.nodes = self.lo + cell * np.stack([ix.ravel(), iy.ravel()], axis=-1)  # [M, 2], node = ix * ny + iy
        src, dst, w = [], [], []
        for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
            ok = (ix + dx < nx) & (iy + dy >= 0) & (iy + dy < ny)
            a = (ix * ny + iy)[ok]
            b = ((ix + dx) * ny + iy + dy)[ok]
            src += [a, b]
            dst += [b, a]
            w += [np.full(2 * a.size, cell * np.hypot(dx, dy))]
        from scipy.sparse import csr_matrix

        m = len(self.nodes)
        g = csr_matrix((np.concatenate(w), (np.concatenate(src), np.concatenate(dst))), shape=(m, m))
        self._csr = (g.data, g.indices, g.indptr)  # the grid once; per env only the weights change
        self.fields = None  # [E, N, M] path length to each robot's goal
        self.next = None  # [E, N, M] each node's next node toward that goal (-9999: the goal itself)
        self._key = None  # (parked [E, N], goals [E, N, 2]) the fields were computed for

    def node_of(self, p: np.ndarray) -> np.ndarray:
        """Nearest grid node of points [..., 2] (clipped to the grid)."""
        ij = np.rint((p - self.lo) / self.cell).astype(np.int64)
        ij = np.clip(ij, 0, np.array(self.shape) - 1)
        return ij[..., 0] * self.shape[1] + ij[..., 1]

    def update(self, env) -> np.ndarray:
        """The fields [E, N, M] for the env's current goals and parked robots."""
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import dijkstra

        e, n = env.num_envs, env.num_agents
        m = len(self.nodes)
        if self.fields is None or self.fields.shape[:2] != (e, n):
            self.fields = np.full((e, n, m), np.inf)
            self.next = np.full((e, n, m), -9999, dtype=np.int32)
            self._key = (np.zeros((e, n), bool), np.full((e, n, 2), np.nan))
        parked, goals = env.parked, env.goals
        stale = np.flatnonzero(np.any(parked != self._key[0], axis=1) | np.any(goals != self._key[1], axis=(1, 2)))
        goal_nodes = self.node_of(goals)  # [E, N]
        for k in stale:  # once per parking event or reset, not per step
            th = env.poses[k, parked[k], 2]  # the barrier keeps the projected points apart
            obst = env.poses[k, parked[k], :2] + self.projection * np.stack([np.cos(th), np.sin(th)], axis=-1)  # [P, 2]
            blocked = np.zeros(m, bool)
            if len(obst):
                d2 = np.sum((self.nodes[:, None] - obst[None]) ** 2, axis=-1)  # [M, P]
                blocked = d2.min(axis=1) < self.clearance ** 2
            blocked[goal_nodes[k]] = False  # a goal is never walled off by the grid's coarseness
            # entering a blocked node costs ``penalty`` x the edge: finite, so a robot that the
            # barrier let closer than the clearance, or whose goal is walled off, still gets the way out
            w, dst, indptr = self._csr
            g = csr_matrix((w * np.where(blocked[dst], self.penalty, 1.0), dst, indptr), shape=(m, m))
            todo = np.flatnonzero(~parked[k])
            if len(todo):
                # every edge exists both ways: in the tree grown from the goal, a node's predecessor
                # is its next step toward the goal
                self.fields[k, todo], self.next[k, todo] = dijkstra(g, directed=True, indices=goal_nodes[k, todo],
                                                                     return_predecessors=True)
        self._key = (parked.copy(), goals.copy())
        return self.fields

    def carrot(self, env, lookahead: int) -> np.ndarray:
        """[E, N, 2] the point ``lookahead`` grid steps along each robot's shortest path (its goal
        once closer than that)."""
        self.update(env)
        e, n = env.num_envs, env.num_agents
        node = self.node_of(env.poses[..., :2])  # [E, N]
        ei, ni = np.meshgrid(np.arange(e), np.arange(n), indexing="ij")
        for _ in range(lookahead):
            nxt = self.next[ei, ni, node]
            node = np.where(nxt >= 0, nxt, node)  # -9999 at the goal node itself
        return np.where((node == self.node_of(env.goals))[..., None], env.goals, self.nodes[node])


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
    sends it away. ``near = 0`` drops the teammate test: a script that uses only what a learned
    actor observes (its own pose and goal).

    ``plan``: the goal is pursued along the shortest path around parked robots (``ParkedPlanner``):
    the allowed move whose landing point (from the clipped waypoint, so a move into a wall lands
    where the robot stands) is closest to the point ``lookahead`` grid steps along the path, and a
    detour takes the other side where the right one is worse by 0.1 m. It reads every parked
    robot's position, which a learned actor does not observe (paper 3.4): at N = 14 it completes
    0.92-0.94 against the greedy script's 0.89-0.90 (docs/scenarios.md). It is navigation's
    intended strategy (the reward audit's, and formation's, which inherits it) and the teacher of
    the imitation warm start.
    """

    def __init__(self, seed: int = 0, detour_steps: int = 2, patience: int = 2, near: float = 0.45,
                 hold: float = 0.8, keep_right: bool = True, yield_: bool = True, plan: bool = False,
                 clearance: float = 0.19, lookahead: int = 3, cell: float = 0.05):
        self.rng = np.random.default_rng(seed)
        self.detour_steps, self.patience, self.near, self.hold = detour_steps, patience, near, hold
        self.keep_right, self.yield_ = keep_right, yield_
        if plan and lookahead < 1:
            raise ValueError(f"lookahead: must be >= 1 grid step, got {lookahead!r}")
        self.plan, self.clearance, self.lookahead, self.cell = plan, clearance, lookahead, cell
        self._planner = None
        self._last_d = None
        self._detour = None  # [E, N] action held, 0 = none
        self._left = None  # [E, N] steps left on the detour
        self._idle = None  # [E, N] consecutive steps without progress

    def __call__(self, env: Scenario, action_mask: np.ndarray | None = None) -> np.ndarray:
        e, n = env.num_envs, env.num_agents
        if self._detour is None or self._detour.shape != (e, n):
            self._detour = np.zeros((e, n), dtype=np.int64)
            self._left = np.zeros((e, n), dtype=np.int64)
            self._idle = np.zeros((e, n), dtype=np.int64)
            self._last_d = np.full((e, n), np.inf)
        pos = env.poses[..., :2]  # [E, N, 2]
        if self.plan:  # pure pursuit of a point on the path, from where the move really lands
            if self._planner is None:
                self._planner = ParkedPlanner(*env.waypoint_box, cell=self.cell, clearance=self.clearance,
                                              projection=env.fleet.c.projection_distance)
            wp = env.candidate_waypoints()  # [E, N, 5, 2], clipped inside the arena
            land = pos[..., None, :] + 0.5 * (wp - pos[..., None, :])
            target = self._planner.carrot(env, self.lookahead)  # [E, N, 2]
        else:
            land = pos[..., None, :] + 0.5 * env.config.step_size * ACTIONS  # [E, N, 5, 2]
            target = env.goals
        d = np.sum((land - target[..., None, :]) ** 2, axis=-1)  # [E, N, 5]
        if action_mask is not None:
            d = np.where(action_mask, d, np.inf)
        act = np.argmin(d, axis=-1)
        dist = np.sqrt(np.sum((pos - env.goals) ** 2, -1))  # [E, N]
        act = np.where(dist < self.hold * env.config.goal_radius, 0, act)
        fresh = env.t[:, None] == 0
        gap = np.sqrt(np.sum((pos[:, :, None] - pos[:, None]) ** 2, axis=-1))  # [E, N, N]
        gap[:, np.arange(n), np.arange(n)] = np.inf
        crowded = gap.min(axis=-1) < self.near if self.near > 0 else np.ones((e, n), bool)  # near 0: blind
        no_progress = (~fresh) & (dist > env.config.goal_radius) & (dist > self._last_d - 0.002)
        self._idle = np.where(no_progress, self._idle + 1, 0)
        stuck = (self._idle >= self.patience) & crowded & (self._left == 0)
        if stuck.any():
            side = self._sideways(act)
            if self.plan:  # the other side where the right one leads away (into a wall, a parked robot)
                left = np.array([3, 3, 4, 2, 1])[act]
                dd = d if action_mask is None else np.where(action_mask, d, np.inf)
                worse = np.take_along_axis(dd, side[..., None], -1)[..., 0] > np.take_along_axis(dd, left[..., None], -1)[..., 0] + 0.1
                side = np.where(worse, left, side)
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

    def __call__(self, env: Scenario, action_mask: np.ndarray | None = None) -> np.ndarray:
        keep = env.reserve_mask()
        return super().__call__(env, keep if action_mask is None else action_mask & keep)


def random_actions(rng: np.random.Generator, action_mask: np.ndarray) -> np.ndarray:
    """Uniform over the allowed actions of each agent ([E, N] ints); never samples a masked action."""
    u = rng.random(action_mask.shape) * action_mask  # masked entries get 0
    return np.argmax(u + action_mask * 1e-12, axis=-1)
