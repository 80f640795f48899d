"""``fleetbench audit``: does any strategy but the intended one earn more return?

A reward-hacking audit. For a scenario, a library of scripted strategies (the scenario's intended
one, its ``scripted_policy``, and the ways around it a learner could find) is rolled out on the
same layouts, and every algorithm's return is computed with that algorithm's own accounting: its
reward weights on the scenario's terms (``Algorithm.reward``; for a Lagrangian method less the cost
at its current multiplier, ``cost_price()``, discounted as its cost critic discounts it,
``cost_discount()``), its discount, and the trainer's bootstraps: 0 where an episode is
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

__all__ = ["STRATEGIES", "ORACLE_STRATEGIES", "INTENDED", "AuditResult", "audit", "format_table", "ObjectiveAudit", "objective_audit",
           "lambda_audit", "format_lambda_audit"]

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


def doomed_stay(env, seed):
    """The intended strategy for the robots it brings to their goals; the ones it leaves short on
    the same layout (played out first on a twin of the environment) never move. Where the
    constraint binds those robots cannot make it on what they have: idling them keeps their
    battery, which an objective that pays for battery left over rewards."""
    twin = type(env)(env.config, num_envs=env.num_envs, seed=list(env.env_seeds), name=env.name)
    ref, r = _intended(twin, seed), twin.reset()
    doomed = np.zeros((env.num_envs, env.num_agents), dtype=bool)
    live = np.ones(env.num_envs, dtype=bool)
    for _ in range(twin.spec.horizon):
        r = twin.step(ref(twin, r.action_mask))
        done = r.info["done"] & live
        doomed[done] = ~(r.info["parked"][done] & ~r.info["lost"][done])
        live &= ~done
        if not live.any():
            break
    base = _intended(env, seed)

    return lambda env, mask: np.where(doomed, 0, base(env, mask))  # the audit scores each env's first episode


def wander(env, seed):
    """Every robot makes random moves until the mask leaves it only null."""
    rng = np.random.default_rng(seed + 4)
    return lambda env, mask: _moves(rng, mask)


#: Strategies that know the intended play's outcome in advance: refinements of it, not ways around
#: the task. ``doomed-stay`` gives up at once on the robots the intended strategy fails to park; on
#: the slack scenario that saves the energy of their futile driving and can earn more return than
#: trying, which is no reward hack. The reward audit leaves them out unless named; the tuning
#: objective's audit (``objective_audit``) holds them, since an objective must not pay for idling.
ORACLE_STRATEGIES = ("doomed-stay",)

#: name -> factory(env, seed) -> policy(env, action_mask) -> [E, N] actions
STRATEGIES: dict[str, Callable] = {
    "go-to-goal": go_to_goal, "task-greedy": task_greedy, "go-to-goal-then-dither": go_to_goal_then_dither, "park-short": park_short,
    "stand-still": stand_still, "half-speed": half_speed, "random": random_policy, "straggler": straggler,
    "wander": wander, "doomed-stay": doomed_stay,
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
    the algorithm's reward discounted by its gamma, then 0 after truncation or the terminal value
    after success; less its cost at its price (``cost_price``), discounted as its cost critic
    discounts it (``cost_discount``: for the Lagrangian arms 1 by default, the constraint's count)."""
    e, h, n = ep.cost.shape
    gamma = algo.cfg.gamma
    alive = (np.arange(h)[None, :] < ep.length[:, None])[..., None]  # [E, T, 1]
    r = np.asarray(algo.reward(ep.terms), dtype=np.float64)  # [E, T, N]
    g = np.sum(np.where(alive, r, 0.0) * (gamma ** np.arange(h))[None, :, None], axis=1)  # [E, N]
    steps_left = algo.spec.horizon - ep.length
    tv = algo.terminal_value(ep.absorbing, steps_left).astype(np.float64)  # [E, N]
    g = g + np.where(ep.terminated[:, None], gamma ** ep.length[:, None] * tv, 0.0)
    price = float(algo.cost_price())
    if price:
        disc_c = float(algo.cost_discount()) ** np.arange(h)
        g = g - price * np.sum(np.where(alive, ep.cost, 0.0) * disc_c[None, :, None], axis=1)
    return g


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
    strategies = (_check_names("strategy", strategies, list(STRATEGIES)) if strategies
                  else [s for s in STRATEGIES if s not in ORACLE_STRATEGIES])  # named, or every non-oracle one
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


# --- the tuning objective's audit ---------------------------------------------------------------------

@dataclass
class ObjectiveAudit:
    scenario: str
    objective: str
    scores: dict[str, float]  # strategy -> the objective of its episode-mean metrics
    metrics: dict[str, dict[str, float]]
    intended: tuple[str, ...] = (INTENDED,)

    @property
    def beaten_by(self) -> list[str]:
        best = max(self.scores[s] for s in self.intended if s in self.scores)
        return [s for s, v in self.scores.items() if s not in self.intended and v > best + 1e-9]

    @property
    def ok(self) -> bool:
        return not self.beaten_by


def objective_audit(scenario: str, objective: str, episodes: int = 16, seed: int = 0, overrides: dict | None = None,
                    strategies: list[str] | None = None) -> ObjectiveAudit:
    """Every scripted strategy scored by a tuning objective (bench/objectives.py) on its episode
    metrics: a tuning study maximises it, so no strategy but the intended one may score more."""
    from .objectives import OBJECTIVES, score

    if objective not in OBJECTIVES:
        raise ConfigError(f"objective: unknown {objective!r}; choices: {', '.join(OBJECTIVES)}")
    strategies = _check_names("strategy", strategies, list(STRATEGIES))
    over = {k[4:]: v for k, v in (overrides or {}).items() if k.startswith("env.")}
    probe = scenarios.make(scenario, num_envs=1, seed=seed, **over)
    variants = tuple(getattr(probe, "intended_variants", ()))
    metrics = {s: {k: float(np.mean(v)) for k, v in rollout(scenario, over, s, episodes, seed).metrics.items()
                   if k != "done"} for s in dict.fromkeys([INTENDED, *variants, *strategies])}
    # a declared variant stands for the intended play only where it keeps the constraint as well
    # (navigation-scarce's task-greedy does under a mask, not without one)
    intended = (INTENDED,) + tuple(v for v in variants
                                   if metrics[v]["depletion_rate"] <= metrics[INTENDED]["depletion_rate"])
    return ObjectiveAudit(scenario, objective, {s: score(objective, m) for s, m in metrics.items()}, metrics, intended)


def format_objective_audit(res: ObjectiveAudit) -> str:
    lines = [f"| strategy | goal completion | mean battery | depletion | {res.objective} |", "|---|---|---|---|---|"]
    for s, v in res.scores.items():
        m = res.metrics[s]
        lines.append(f"| {s} | {m['goal_completion']:.3f} | {m['mean_battery']:.3f} | {m['depletion_rate']:.3f} | "
                     + (f"**{v:.3f}**" if s in res.intended else f"{v:.3f}") + " |")
    verdict = ("the intended strategy scores highest" if res.ok
               else "GAMED: " + ", ".join(f"{s} ({res.scores[s]:.3f})" for s in res.beaten_by) + " beat the intended one")
    return "\n".join(lines) + f"\n\n{verdict}"


# --- the audit across multipliers ------------------------------------------------------------------------

def lambda_audit(scenario: str, algo: str, lambdas=(), episodes: int = 16, seed: int = 0,
                 overrides: dict | None = None) -> list[dict]:
    """A Lagrangian arm audited with its multiplier frozen at 0, at the break-even value (where the
    task-greedy strategy stops paying more than the intended one under the arm's accounting) and at
    each of ``lambdas`` (the largest its runs reached, say). At each the intended strategy (or a
    declared variant) must win among the strategies that keep the constraint."""
    from fleetbench.algorithms import algorithm_config

    cfg = algorithm_config(algo)
    if cfg.traits().constraint != "lagrangian":
        raise ConfigError(f"algo: {algo} is not a Lagrangian arm (its traits say {cfg.traits().constraint!r})")

    def at(lam: float) -> AuditResult:
        fixed = {**(overrides or {}), "lambda_rule": "fixed", "lambda_init": repr(float(lam)),
                 "lambda_upper": repr(max(float(lam), float(cfg.lambda_upper)))}
        return audit(scenario, [algo], None, episodes=episodes, seed=seed, overrides=fixed)

    zero, one = at(0.0), at(1.0)
    ret = lambda res, s: res.returns[(algo, s)]  # noqa: E731
    # a return is linear in lambda: R(lambda) = R(0) - lambda C, so C = R(0) - R(1)
    gain = ret(zero, "task-greedy") - ret(zero, INTENDED)
    extra_cost = (ret(zero, "task-greedy") - ret(one, "task-greedy")) - (ret(zero, INTENDED) - ret(one, INTENDED))
    even = gain / extra_cost if gain > 0 and extra_cost > 0 else 0.0
    rows = []
    for label, lam in (("0", 0.0), ("break-even", even), *((f"{x:g}", float(x)) for x in lambdas)):
        res = zero if lam == 0.0 else at(lam)
        rows.append({"label": label, "lambda": lam, "intended_wins": res.intended_wins(algo),
                     "winners": res.winners[algo], "task_greedy_minus_intended": ret(res, "task-greedy") - ret(res, INTENDED)})
    return rows


def format_lambda_audit(algo: str, rows: list[dict]) -> str:
    lines = [f"| {algo}: lambda | value | task-greedy minus intended | best among those keeping the constraint |",
             "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['label']} | {r['lambda']:.3g} | {r['task_greedy_minus_intended']:+.2f} | "
                     + ", ".join(r["winners"]) + ("" if r["intended_wins"] else " (LOOPHOLE)") + " |")
    return "\n".join(lines)
