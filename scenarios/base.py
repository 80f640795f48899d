"""The scenario contract: :class:`Scenario`, the base class every batched fleetbench scenario extends.

A scenario is a :class:`Scenario` subclass registered with ``@register_scenario(name, ConfigClass)``
(or ``register_family`` for one config at several fleet sizes; third-party ones through the
entry-point group ``fleetbench.scenarios``) and built by ``scenarios.make(name, num_envs, seed,
**overrides)`` as ``cls(config, num_envs=..., seed=..., name=...)``. The config is a frozen
dataclass holding every default once, with a ``validate()`` that raises
:class:`fleetbench.common.ConfigError` naming the field and the rule (``fleetbench.common.need``).
Everything is batched over E environments and N agents, batch dimensions first.

What the trainer, the algorithms, the views and the export read
    ``spec``: a :class:`ScenarioSpec` (below), instead of any scenario's layout.
    ``config``, ``name``, ``num_envs`` (E), ``num_agents`` (N), ``env_seeds`` (E ints).
    ``reset(seed=None) -> StepResult``: every environment starts a new episode. ``seed`` (an int
    or E ints) reseeds first; reset and step never consume any other randomness.
    ``step(actions) -> StepResult``: ``actions`` is an int array [E, N] in [0, spec.num_actions).
    Finished environments reset inside ``step`` (autoreset): the returned observation is the new
    episode's, the finished one's is in ``info["final_obs"]`` / ``info["final_state"]``.
    ``current() -> StepResult``: the current observation without stepping (after ``set_state``).
    ``get_state() -> dict`` / ``set_state(dict)``: everything that evolves, RNGs included, so a
    restored environment continues bitwise like the original (exact resume).

The hooks a subclass overrides (public; :class:`~fleetbench.scenarios.NavigationEnv` implements
each, and a scenario built on it overrides only what differs, as the formation example does)
    ``sample_layout(rng) -> (starts [N, 2], goals [N, 2], headings [N])``: one episode's layout.
    ``reward_terms(events) -> dict``: this step's unweighted terms over ``spec.reward_terms``,
    each [E, N], from the step's per-robot events; ``absorbing_terms(terms)``: what a terminated
    state pays per step to the horizon (below).
    ``episode_metrics(done) -> dict``: the metrics of the episodes that just ended.
    ``scripted_policy(seed) -> callable`` (None where the scenario has none): a hand-written
    policy, called as ``policy(env, action_mask) -> [E, N]`` ints once per step: the scenario's
    *intended* strategy. The reward audit (bench/audit.py, run by the conformance kit) holds
    every other scripted strategy to at most its return, and it is the teacher of
    ``train.imitation_iters`` (bench/imitation.py). A scenario without one fails the kit's audit
    check and cannot be warm-started by imitation. A scenario whose constraint binds at the
    optimum sets ``spec.constraint_binds``: its intended strategy keeps the constraint, and the
    audit compares it only with strategies that keep it too.

What scripted strategies read (the audit's and the scenario's own): ``poses [E, N, 3]`` (x, y,
heading), ``goals [E, N, 2]``, ``t [E]`` (RL steps into the episode), ``goal_radius`` (m) and
``waypoint_box`` ((lo, hi): where waypoints may lie).

``env_version`` (class attribute, also ``spec.env_version``): what the scenario's episodes mean.
Bump it when an episode rule, a reward term or a metric changes meaning: every run records it,
and a run of another version is never resumed or counted as this scenario's.

:class:`StepResult` (fields also readable as ``r["name"]``)
    ``obs [E, N, spec.obs_dim]`` float32 and ``state [E, N, spec.state_dim]`` float32, laid out
    as ``spec.obs_fields`` / ``spec.state_fields`` say (state: an agent-specific global state for
    a centralised critic). ``action_mask [E, N, A]`` bool, True = allowed; action 0 is always
    allowed (a row is never all False), and the scenario itself turns a masked action sent
    anyway into action 0. ``reward_terms``: a dict holding every name of ``spec.reward_terms``,
    each [E, N], unweighted (weights are the algorithm's). ``cost [E, N]``: the constraint
    signal (a Lagrangian method's cost). ``terminated [E]`` / ``truncated [E]`` bool: a success
    end versus the time limit at ``spec.horizon``. The horizon is part of the task (the critic's
    state should say the time left), so the trainer bootstraps 0 on truncation and, on
    termination, the absorbing terms below to the horizon.

``info`` keys, on every ``step``
    ``"done" [E]``: terminated | truncated. ``"collisions" [E]``: colliding pairs this step.
    When any is done: ``"final_obs"``, ``"final_state"`` (as obs/state) and ``"episode"``, a
    dict of [E] arrays holding every name of ``spec.episode_metrics`` plus ``"done"`` [E] (which
    entries are valid); it includes ``"cost"`` (the episode's summed cost) and ``"length"``.
    Optionally ``"final_action_mask"`` (as action_mask): the mask that belongs to ``final_obs``
    (the PettingZoo view reports it with the final observation; all-allowed where absent).
    When any is terminated: optionally ``"absorbing_terms"``, a dict of [E, N] arrays over
    ``spec.reward_terms``: what the terminated state would pay per step if the episode ran on to
    the horizon (valid where terminated; all 0 where absent). A scenario whose success state keeps
    paying per-step bonuses must report them here, or finishing is worth less than not finishing
    (``fleetbench audit`` finds that).

Reward-term vocabulary: the main objective is ``"task"`` (weight 1 in every algorithm); a scenario
with batteries names its energy terms as in :data:`ENERGY_TERMS`, so that EA-/SEA-MAPPO's weights
apply to it unchanged, and one with a safety layer reports its interventions as
:data:`SAFETY_LAYER_TERMS`. Terms an algorithm has no weight for count 0.

The conformance kit (``fleetbench check scenario NAME``, ``fleetbench.bench.conformance``) tests all of this.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar, Sequence

import numpy as np

from fleetbench.common import ConfigError

__all__ = ["Scenario", "ScenarioSpec", "StepResult", "TASK_TERM", "ENERGY_TERMS", "SAFETY_LAYER_TERMS", "env_seeds",
           "spaced_points"]

TASK_TERM = "task"
#: The energy-aware terms' shared names (docs/energy.md 5): efficiency, load balance, safety shaping,
#: readiness and the depletion penalty.
ENERGY_TERMS = ("energy", "balance", "safety", "ready", "deplete")
#: What the safety layer did: ``intervene`` is -1 for a robot whose chosen action the scenario's
#: mask replaced (by null) this step, else 0: the penalty of action replacement (Krasowski et al.,
#: TMLR 2023). A method that masks its own policy never triggers it.
SAFETY_LAYER_TERMS = ("intervene",)


@dataclass(frozen=True)
class ScenarioSpec:
    """What a scenario exposes about its data, by name. Widths are numbers of columns."""

    num_agents: int
    horizon: int  # RL steps before truncation
    actions: tuple[str, ...]  # action names by index; 0 is the always-allowed no-op
    obs_fields: tuple[tuple[str, int], ...]  # (name, width) in column order
    state_fields: tuple[tuple[str, int], ...]
    reward_terms: tuple[str, ...]
    episode_metrics: tuple[str, ...]  # keys of info["episode"] besides "done"
    headline_metrics: tuple[str, ...]  # summarised in logs; the first is the task's success rate
    energy_fields: tuple[str, ...] = ()  # obs/state fields a method without energy observation drops
    # True where the task-optimal policy violates the cost constraint by design (the scarce
    # navigation family): the reward audit then holds the intended strategy above the strategies
    # that keep the constraint (cost 0), and checks that the task-greedy one earns more without it
    constraint_binds: bool = False
    env_version: int = 1  # what the episodes mean (the scenario class's env_version)

    @property
    def num_actions(self) -> int:
        return len(self.actions)

    @property
    def obs_dim(self) -> int:
        return sum(w for _, w in self.obs_fields)

    @property
    def state_dim(self) -> int:
        return sum(w for _, w in self.state_fields)

    def columns(self, kind: str, drop: tuple[str, ...] = ()) -> np.ndarray:
        """Indices of the ``kind`` ("obs" or "state") columns that remain without fields ``drop``."""
        fields = self.obs_fields if kind == "obs" else self.state_fields
        unknown = set(drop) - {name for name, _ in fields}
        if unknown:
            raise ValueError(f"{kind} fields {sorted(unknown)} are not in the spec")
        keep, at = [], 0
        for name, width in fields:
            if name not in drop:
                keep.extend(range(at, at + width))
            at += width
        return np.asarray(keep, dtype=np.int64)


@dataclass
class StepResult:
    """What crosses the env/algorithm boundary. Fields are attributes, also readable as ``r["name"]``."""

    obs: np.ndarray  # [E, N, D] float32
    state: np.ndarray  # [E, N, S] float32, agent-specific global state for a centralised critic
    action_mask: np.ndarray  # [E, N, A] bool, True = allowed; column 0 (the no-op) is always True
    reward_terms: dict[str, np.ndarray]  # each [E, N]
    cost: np.ndarray  # [E, N]
    terminated: np.ndarray  # [E] bool
    truncated: np.ndarray  # [E] bool
    info: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, key: str) -> Any:
        return getattr(self, key)

    def keys(self) -> list[str]:
        return [f.name for f in dataclasses.fields(self)]


def state_problem(ref: Any, got: Any, where: str = "state", optional: frozenset = frozenset()) -> str | None:
    """Where ``got`` (a saved state) differs in structure from ``ref`` (this object's own
    ``get_state()``): a missing key, an array of another shape or kind, a list of another length,
    a number where text was. None when it fits. Restoring from a file someone else wrote then
    fails before anything is set, with the one-line error, instead of half-way with a KeyError."""
    if isinstance(ref, dict):
        if not isinstance(got, dict):
            return f"{where} must be a mapping"
        for k, v in ref.items():
            if k not in got:
                if k in optional:
                    continue
                return f"{where}.{k} is missing"
            bad = state_problem(v, got[k], f"{where}.{k}", optional)
            if bad:
                return bad
        return None
    if isinstance(ref, np.ndarray):
        ok = isinstance(got, np.ndarray) and got.shape == ref.shape and (
            got.dtype.kind == ref.dtype.kind or {got.dtype.kind, ref.dtype.kind} <= {"i", "u"})
        return None if ok else f"{where} must be an array of shape {list(ref.shape)} ({ref.dtype.kind} kind)"
    if isinstance(ref, (list, tuple)):
        if not isinstance(got, (list, tuple)) or len(got) != len(ref):
            return f"{where} must be a list of {len(ref)}"
        return next((b for i, (r, g) in enumerate(zip(ref, got)) if (b := state_problem(r, g, f"{where}[{i}]", optional))),
                    None)
    if isinstance(ref, bool) or ref is None:
        return None if type(got) is type(ref) or ref is None else f"{where} must be true or false"
    if isinstance(ref, (int, float)):
        ok = isinstance(got, (int, float)) and not isinstance(got, bool) and (isinstance(ref, float) or isinstance(got, int))
        return None if ok else f"{where} must be a number"
    if isinstance(ref, str):
        return None if isinstance(got, str) else f"{where} must be text"
    return None


def env_seeds(seed: int | Sequence[int], num_envs: int) -> list[int]:
    """Per-environment seeds: an int seeds E independent streams (prefix-stable: env e's seed does
    not depend on ``num_envs``), or a sequence gives E seeds as they are."""
    def ok(s) -> bool:
        return isinstance(s, (int, np.integer)) and not isinstance(s, (bool, np.bool_)) and 0 <= s < 2 ** 64

    if ok(seed):
        return [int(s) for s in np.random.SeedSequence(int(seed)).generate_state(num_envs, dtype=np.uint64)]
    seeds = list(seed) if isinstance(seed, (list, tuple, np.ndarray)) else None
    if seeds is None or len(seeds) != num_envs or not all(ok(s) for s in seeds):
        raise ConfigError(f"seed: must be an integer in [0, 2**64) or a sequence of {num_envs} of them, got {seed!r}")
    return [int(s) for s in seeds]


def spaced_points(cand: np.ndarray, k: int, spacing: float) -> np.ndarray | None:
    """The first ``k`` of the candidate points [M, 2] that keep ``spacing`` from every point taken
    before them (greedy acceptance, in candidate order), or None if fewer than ``k`` fit: the
    layout sampler of navigation and of scenarios built on it."""
    mind = np.full(len(cand), np.inf)
    picked = []
    for _ in range(k):
        ok = np.flatnonzero(mind >= spacing ** 2)
        if ok.size == 0:
            return None
        picked.append(ok[0])
        mind = np.minimum(mind, np.sum((cand - cand[ok[0]]) ** 2, axis=1))
    return cand[picked]


class Scenario:
    """Base class of a batched scenario (the module docstring is the contract). It holds the
    config, the sizes and one random stream per environment (``_rngs``, seeded by ``seed_all``),
    the only randomness reset and step may use."""

    env_version: ClassVar[int] = 1
    #: The intended strategy's factory, ``scripted_policy(seed)``; None: the scenario has none.
    scripted_policy = None
    spec: ScenarioSpec
    poses: np.ndarray  # [E, N, 3]
    goals: np.ndarray  # [E, N, 2]
    t: np.ndarray  # [E]

    def __init__(self, config: Any, num_envs: int = 1, seed: int | Sequence[int] = 0, name: str = ""):
        self.config = config
        self.name = name
        self.num_envs = num_envs
        self.num_agents = config.num_agents
        self.seed_all(seed)

    def seed_all(self, seed: int | Sequence[int]) -> None:
        self.env_seeds = env_seeds(seed, self.num_envs)
        self._rngs = [np.random.default_rng(s) for s in self.env_seeds]

    @property
    def goal_radius(self) -> float:
        return float(self.config.goal_radius)

    # --- the contract ------------------------------------------------------------------------
    def reset(self, seed: int | Sequence[int] | None = None) -> StepResult:
        raise NotImplementedError

    def step(self, actions: Any) -> StepResult:
        raise NotImplementedError

    def current(self) -> StepResult:
        raise NotImplementedError

    def get_state(self) -> dict:
        raise NotImplementedError

    def set_state(self, state: dict) -> None:
        raise NotImplementedError

    # --- the hooks -----------------------------------------------------------------------------
    def sample_layout(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def reward_terms(self, events: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def absorbing_terms(self, terms: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """What the terminated state pays per step to the horizon: nothing, by default."""
        return {k: np.zeros_like(v) for k, v in terms.items()}

    def episode_metrics(self, done: np.ndarray) -> dict[str, np.ndarray]:
        raise NotImplementedError
