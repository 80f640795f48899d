"""The scenario contract: what every batched fleetbench scenario provides (the whole of it is here).

A scenario is a class registered with ``@register_scenario(name, ConfigClass)`` (or through the
entry-point group ``fleetbench.scenarios``) and built by ``scenarios.make(name, num_envs, seed,
**overrides)`` as ``cls(config, num_envs=..., seed=..., name=...)``. The config is a frozen dataclass
holding every default once, with a ``validate()`` that raises :class:`common.ConfigError` naming
the field and the rule. Everything is batched over E environments and N agents, batch dimensions
first.

Attributes
    ``spec``: a :class:`ScenarioSpec` (below): what the trainer, the algorithms, the PettingZoo
    and TorchRL views and the export read instead of any scenario's layout.
    ``config``, ``name``, ``num_envs`` (E), ``num_agents`` (N), ``env_seeds`` (E ints).

Methods
    ``reset(seed=None) -> StepResult``: every environment starts a new episode. ``seed`` (an int
    or E ints) reseeds first; reset and step never consume any other randomness.
    ``step(actions) -> StepResult``: ``actions`` is an int array [E, N] in [0, spec.num_actions).
    Finished environments reset inside ``step`` (autoreset): the returned observation is the new
    episode's, the finished one's is in ``info["final_obs"]`` / ``info["final_state"]``.
    ``current() -> StepResult``: the current observation without stepping (after ``set_state``).
    ``get_state() -> dict`` / ``set_state(dict)``: everything that evolves, RNGs included, so a
    restored environment continues bitwise like the original (exact resume).

Optional
    ``scripted_policy(seed) -> callable``: a hand-written policy, called as ``policy(env,
    action_mask) -> [E, N]`` ints once per step: the scenario's *intended* strategy. The reward
    audit (bench/audit.py, run by the conformance kit) holds every other scripted strategy to at
    most its return, and it is the teacher of ``train.imitation_iters`` (bench/imitation.py). A
    scenario without one fails the kit's audit check and cannot be warm-started by imitation.
    A scenario whose constraint binds at the optimum sets ``spec.constraint_binds``: its intended
    strategy keeps the constraint, and the audit compares it only with strategies that keep it too.

``StepResult`` (``scenarios.navigation.StepResult``; fields also readable as ``r["name"]``)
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

The conformance kit (``fleetbench check scenario NAME``, ``bench.conformance``) tests all of this.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ScenarioSpec", "TASK_TERM", "ENERGY_TERMS", "SAFETY_LAYER_TERMS"]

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

    def field_slice(self, kind: str, name: str) -> slice:
        """The columns of field ``name`` of ``kind`` ("obs" or "state")."""
        at = 0
        for fname, width in (self.obs_fields if kind == "obs" else self.state_fields):
            if fname == name:
                return slice(at, at + width)
            at += width
        raise KeyError(f"{kind} has no field {name!r}")
