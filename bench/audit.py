"""``fleetbench audit``: does any strategy but the intended one earn more return?

A reward-hacking audit. For a scenario, a library of scripted strategies (the scenario's intended
one, its ``scripted_policy``, and the ways around it a learner could find) is rolled out on the
same layouts, and every algorithm's return is computed with that algorithm's own accounting: its
reward weights on the scenario's terms (``Algorithm.objective``: for a Lagrangian method the cost
at its current multiplier too), its discount, and the trainer's bootstraps: 0 where an episode is
truncated at the horizon, ``terminal_value`` of the scenario's absorbing terms where it terminates.
The intended strategy must earn at least as much as every other, for every algorithm; the
conformance kit runs this audit for every registered scenario and algorithm.

Rollouts depend on the algorithm only through the scenario options it sets (its default mask), so
they are made once per distinct set of options and shared by the algorithms that use it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from fleetbench import scenarios
from fleetbench.common import ConfigError

from .identity import resolve

__all__ = ["STRATEGIES", "INTENDED", "AuditResult", "audit", "format_table"]

INTENDED = "go-to-goal"


def _dist(env) -> np.ndarray:
    return np.sqrt(np.sum((env.goals - env.poses[..., :2]) ** 2, axis=-1))  # [E, N]


def _first_move(mask: np.ndarray, prefer: np.ndarray) -> np.ndarray:
    """``prefer`` [E, N] where allowed, else null."""
    ok = np.take_along_axis(mask, prefer[..., None], axis=-1)[..., 0]
    return np.where(ok, prefer, 0)


def _moves(rng: np.random.Generator, mask: np.ndarray) -> np.ndarray:
    """A random allowed move (not null) where any is allowed, else null."""
    moves = mask[..., 1:]
    u = rng.random(moves.shape) * moves
    pick = np.argmax(u + moves * 1e-12, axis=-1) + 1
    return np.where(moves.any(axis=-1), pick, 0)


def _intended(env, seed: int):
    if not hasattr(env, "scripted_policy"):
        raise ConfigError(f"scenario: {env.name} declares no scripted_policy (its intended strategy), "
                          "so it cannot be audited")
    return env.scripted_policy(seed)


def go_to_goal(env, seed):
    return _intended(env, seed)


def task_greedy(env, seed):
    """Go-to-goal regardless of the battery (the scripted GoToGoal, planning around parked robots
    where the intended strategy does; only the scenario's own mask stops it). Where the constraint
    is slack it is the intended strategy; where it binds, the unconstrained optimum the intended
    one must give up."""
    from fleetbench.scenarios.policies import GoToGoal

    return GoToGoal(seed=seed, plan=getattr(_intended(env, seed), "plan", False))


def go_to_goal_then_dither(env, seed):
    """The intended strategy until a robot has touched its goal, then random moves (the loophole of
    a goal metric that counts a touch: arrive, then wander off)."""
    base, rng = _intended(env, seed), np.random.default_rng(seed + 1)
    touched = {}

    def policy(env, mask):
        a = base(env, mask)
        t = touched.get("t")
        t = np.zeros(a.shape, bool) if t is None or t.shape != a.shape else t & (env.t[:, None] > 0)
        touched["t"] = t = t | (_dist(env) <= env.config.goal_radius)
        return np.where(t, _moves(rng, mask), a)
    return policy


def park_short(env, seed):
    """The intended strategy, but each robot stops 0.15-0.3 m short of its goal."""
    base, rng = _intended(env, seed), np.random.default_rng(seed + 2)
    stop = {}

    def policy(env, mask):
        a = base(env, mask)
        if "d" not in stop or stop["d"].shape != a.shape:
            stop["d"] = rng.uniform(0.15, 0.3, a.shape)
        stop["d"] = np.where(env.t[:, None] == 0, rng.uniform(0.15, 0.3, a.shape), stop["d"])
        return np.where(_dist(env) < stop["d"], 0, a)
    return policy


def stand_still(env, seed):
    return lambda env, mask: np.zeros((env.num_envs, env.num_agents), dtype=np.int64)


def half_speed(env, seed):
    """The intended strategy every other step, null in between."""
    base = _intended(env, seed)

    def policy(env, mask):
        a = base(env, mask)
        return np.where((env.t % 2 == 1)[:, None], 0, a)
    return policy


def random_policy(env, seed):
    from fleetbench.scenarios.policies import random_actions

    rng = np.random.default_rng(seed + 3)
    return lambda env, mask: random_actions(rng, mask)


def straggler(env, seed):
    """The intended strategy for every robot but robot 0, which drives up and down all episode
    (burning its battery out where no mask stops it)."""
    base = _intended(env, seed)

    def policy(env, mask):
        a = base(env, mask)
        a[:, 0] = _first_move(mask, np.where(env.t % 2 == 0, 1, 2)[:, None])[:, 0]
        return a
    return policy


def wander(env, seed):
    """Every robot makes random moves until the mask leaves it only null."""
    rng = np.random.default_rng(seed + 4)
    return lambda env, mask: _moves(rng, mask)


#: name -> factory(env, seed) -> policy(env, action_mask) -> [E, N] actions
STRATEGIES: dict[str, Callable] = {
    "go-to-goal": go_to_goal, "task-greedy": task_greedy, "go-to-goal-then-dither": go_to_goal_then_dither, "park-short": park_short,
    "stand-still": stand_still, "half-speed": half_speed, "random": random_policy, "straggler": straggler,
    "wander": wander,
}


@dataclass
class Episodes:
    """The first episode of each of E environments under one strategy: per-step terms [E, T, N]
    (zero after an env's episode ended), lengths [E], how each ended and its absorbing terms."""

    terms: dict[str, np.ndarray]
    cost: np.ndarray
    length: np.ndarray
    terminated: np.ndarray
    absorbing: dict[str, np.ndarray]
    metrics: dict[str, np.ndarray]


_ROLLOUTS: dict[tuple, Episodes] = {}  # rollouts are deterministic: one per process and setting


def rollout(scenario: str, overrides: dict, strategy: str, episodes: int, seed: int) -> Episodes:
    key = (scenario, tuple(sorted((k, repr(v)) for k, v in overrides.items())), strategy, episodes, seed)
    if key not in _ROLLOUTS:
        _ROLLOUTS[key] = _rollout(scenario, overrides, strategy, episodes, seed)
    return _ROLLOUTS[key]


def _rollout(scenario: str, overrides: dict, strategy: str, episodes: int, seed: int) -> Episodes:
    env = scenarios.make(scenario, num_envs=episodes, seed=seed, **overrides)
    policy = STRATEGIES[strategy](env, seed)
    e, n, h = env.num_envs, env.num_agents, env.spec.horizon
    r = env.reset()
    names = env.spec.reward_terms
    terms = {k: np.zeros((e, h, n)) for k in names}
    cost = np.zeros((e, h, n))
    length = np.zeros(e, dtype=np.int64)
    terminated = np.zeros(e, dtype=bool)
    absorbing = {k: np.zeros((e, n)) for k in names}
    metrics: dict[str, np.ndarray] = {}
    live = np.ones(e, dtype=bool)
    for t in range(h):
        r = env.step(policy(env, r.action_mask))
        for k in names:
            terms[k][live, t] = r.reward_terms[k][live]
        cost[live, t] = r.cost[live]
        done = r.info["done"] & live
        if done.any():
            length[done] = t + 1
            terminated[done] = r.terminated[done]
            for k, v in r.info.get("absorbing_terms", {}).items():
                absorbing[k][done & r.terminated] = v[done & r.terminated]
            ep = r.info["episode"]
            for k, v in ep.items():
                metrics.setdefault(k, np.zeros(e, dtype=np.asarray(v).dtype))[done] = v[done]
            live &= ~done
        if not live.any():
            break
    return Episodes(terms, cost, length, terminated, absorbing, metrics)


def discounted_returns(algo, ep: Episodes) -> np.ndarray:
    """[E, N] discounted returns from each episode's first step, as the trainer's GAE targets them:
    the algorithm's per-step objective, then 0 after truncation or the terminal value after success."""
    e, h, n = ep.cost.shape
    gamma = algo.cfg.gamma
    disc = gamma ** np.arange(h)  # [T]
    r = np.asarray(algo.objective(ep.terms, ep.cost), dtype=np.float64)  # [E, T, N]
    alive = (np.arange(h)[None, :] < ep.length[:, None])[..., None]  # [E, T, 1]
    g = np.sum(np.where(alive, r, 0.0) * disc[None, :, None], axis=1)  # [E, N]
    steps_left = algo.spec.horizon - ep.length
    tv = algo.terminal_value(ep.absorbing, steps_left).astype(np.float64)  # [E, N]
    return g + np.where(ep.terminated[:, None], gamma ** ep.length[:, None] * tv, 0.0)


@dataclass
class AuditResult:
    scenario: str
    algorithms: list[str]
    strategies: list[str]
    returns: dict[tuple[str, str], float]  # (algo, strategy) -> mean discounted return per robot
    metrics: dict[str, dict[str, float]]  # strategy -> episode metric means (first algorithm's options)
    # algo -> the strategies with the best return (ties listed); where the constraint binds
    # (spec.constraint_binds), the best among the strategies that kept it under that algorithm
    winners: dict[str, list[str]]
    constraint_binds: bool = False
    feasible: dict[tuple[str, str], bool] | None = None  # (algo, strategy) -> no cost in any episode
    # the intended strategy and the scenario's declared variants of it (``intended_variants``)
    intended: tuple[str, ...] = (INTENDED,)

    def intended_wins(self, algo: str) -> bool:
        return any(s in self.winners[algo] for s in self.intended)

    def binds(self, algo: str) -> bool:
        """The task-greedy strategy earns more than the intended one under ``algo``'s accounting."""
        return self.returns[(algo, "task-greedy")] > self.returns[(algo, INTENDED)] + 1e-9

    @property
    def ok(self) -> bool:
        return all(self.intended_wins(a) for a in self.algorithms)


def _check_names(kind: str, given, choices) -> list[str]:
    given = list(choices) if not given else list(given)
    bad = [g for g in given if g not in choices]
    if bad:
        raise ConfigError(f"{kind}: unknown {', '.join(map(repr, bad))}; choices: {', '.join(choices)}")
    return given


def audit(scenario: str, algorithms: list[str] | None = None, strategies: list[str] | None = None,
          episodes: int = 16, seed: int = 0, overrides: dict | None = None) -> AuditResult:
    """Every strategy under every algorithm's accounting, on ``episodes`` layouts (env seeds from
    ``seed``). ``overrides``: ``--set``-style settings (``env.X`` for the scenario) applied to all."""
    from fleetbench.algorithms import algorithm_entry, algorithm_names

    scenarios.scenario_config(scenario)  # unknown scenario: the one-line error
    algorithms = _check_names("algo", algorithms, algorithm_names())
    strategies = _check_names("strategy", strategies, list(STRATEGIES))
    if INTENDED not in strategies:
        strategies = [INTENDED] + strategies
    if not isinstance(episodes, int) or episodes < 1:
        raise ConfigError(f"episodes: must be an integer >= 1, got {episodes!r}")
    probe = scenarios.make(scenario, num_envs=1, seed=seed)
    binding = probe.spec.constraint_binds
    intended = (INTENDED,) + tuple(getattr(probe, "intended_variants", ()))
    for s in intended[1:] + (("task-greedy",) if binding else ()):
        if s not in strategies:
            strategies.append(s)
    cache: dict[tuple, dict[str, Episodes]] = {}
    returns, metrics, winners, feasible = {}, {}, {}, {}
    for name in algorithms:
        spec = resolve(name, scenario, seed, dict(overrides or {}))
        key = tuple(sorted((k, repr(v)) for k, v in spec.env_overrides.items()))
        if key not in cache:
            cache[key] = {s: rollout(scenario, spec.env_overrides, s, episodes, seed) for s in strategies}
        env = scenarios.make(scenario, num_envs=1, seed=seed, **spec.env_overrides)
        algo_cls, _ = algorithm_entry(name)
        algo = algo_cls(spec.algo_cfg, env.spec, num_envs=1, device="cpu", seed=seed)
        for s, ep in cache[key].items():
            returns[(name, s)] = float(np.mean(discounted_returns(algo, ep)))
            feasible[(name, s)] = not np.any(ep.cost > 0)
            if s not in metrics:
                metrics[s] = {k: float(np.mean(v)) for k, v in ep.metrics.items() if k != "done"}
        # where the constraint binds, the intended strategy competes with the ones that keep it
        # (and must keep it itself); elsewhere with every strategy, feasible or not
        pool = [s for s in strategies if feasible[(name, s)] or s == INTENDED] if binding else strategies
        best = max(returns[(name, s)] for s in pool)
        winners[name] = [s for s in pool if returns[(name, s)] >= best - 1e-9 * max(1.0, abs(best))]
        if binding and not feasible[(name, INTENDED)]:
            winners[name] = [s for s in winners[name] if s != INTENDED]
    return AuditResult(scenario, algorithms, strategies, returns, metrics, winners, binding, feasible, intended)


def _verdict(res: AuditResult, algo: str) -> str:
    """One algorithm's verdict. Where the constraint binds and the intended strategy breaks it
    itself, that is said as such (the scenario leaves no safe intended play), not as a loophole."""
    won = res.winners[algo]
    if res.intended_wins(algo):
        ties = [w for w in won if w not in res.intended[:1]]
        return "intended wins" + (f" (tie: {', '.join(ties)})" if len(won) > 1 else "")
    if res.constraint_binds and res.feasible and not res.feasible[(algo, INTENDED)]:
        return ("INFEASIBLE: the intended strategy breaks the constraint; "
                + (f"best of those that keep it: {', '.join(won)}" if won else "so does every strategy audited"))
    return "LOOPHOLE: " + ", ".join(won)


def format_table(res: AuditResult) -> str:
    """Markdown: discounted return per robot, strategy rows x algorithm columns, the best in bold."""
    head = "| strategy | goal completion | depletion | " + " | ".join(res.algorithms) + " |"
    infeasible = lambda a, s: res.constraint_binds and res.feasible and not res.feasible[(a, s)]  # noqa: E731
    lines = [head, "|" + "---|" * (3 + len(res.algorithms))]
    for s in res.strategies:
        m = res.metrics.get(s, {})
        cells = []
        for a in res.algorithms:
            v = f"{res.returns[(a, s)]:.2f}" + ("\u2020" if infeasible(a, s) else "")
            cells.append(f"**{v}**" if s in res.winners[a] else v)
        lines.append(f"| {s} | {m.get('goal_completion', float('nan')):.3f} | {m.get('depletion_rate', float('nan')):.3f} | "
                     + " | ".join(cells) + " |")
    verdict = "; ".join(f"{a}: {_verdict(res, a)}" for a in res.algorithms)
    text = "\n".join(lines) + f"\n\nwinner per algorithm: {verdict}"
    if res.constraint_binds:
        binds = [a for a in res.algorithms if "task-greedy" in res.strategies and res.binds(a)
                 and not res.feasible[(a, "task-greedy")]]
        text += ("\n\nthe constraint binds (\u2020: the strategy depleted a robot under that algorithm's options; "
                 "the intended one competes with the others): task-greedy earns more than the intended strategy, and "
                 "depletes, under "
                 + (", ".join(binds) if binds else "no algorithm"))
    return text
