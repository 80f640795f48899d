"""Typed configs of the algorithms: every default once (paper Tables 2, 3 and A2; docs/reference.md, sections 4-5)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from fleetbench.common import need
from fleetbench.scenarios.base import ENERGY_TERMS, SAFETY_LAYER_TERMS, TASK_TERM

from .base import Traits

#: Multiplier rules (algorithms/lagrange.py; listed here so that configs import no torch).
LAMBDA_RULES = ("gradient", "adam", "fixed")
#: How the cost advantage is scaled against the reward's (MAPPOLagConfig.cost_scale).
COST_SCALES = ("reward", "none")

__all__ = ["MAPPOConfig", "EAMAPPOConfig", "SEAMAPPOConfig", "ReplaceConfig", "ReplacePenaltyConfig", "MAPPOLagConfig",
           "MAPPOPIDLagConfig", "REWARD_TERMS"]

#: The reward terms these configs weight: the scenario contract's vocabulary (scenarios/base.py).
REWARD_TERMS = (TASK_TERM,) + ENERGY_TERMS + SAFETY_LAYER_TERMS


@dataclass(frozen=True)
class MAPPOConfig:
    """Recurrent MAPPO with the paper's hyperparameters. MAPPO proper: task reward only, no battery obs."""

    #: ``fleetbench tune``'s search space, KEY -> (low, high, "linear" | "log"): each arm's own key
    #: parameters (issue 26's protocol; docs/algorithms.md, "Tuning"). MAPPO has none: the PPO
    #: settings are shared by every arm and stay the paper's.
    tuning_space: ClassVar[dict] = {}

    # optimisation (Table A2)
    lr: float = 0.002
    critic_lr: float = 0.002
    adam_eps: float = 1e-5
    max_grad_norm: float = 0.5
    # PPO
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    entropy_coef: float = 0.01
    value_coef: float = 0.5
    value_clip: float = 0.2
    huber_delta: float = 10.0
    ppo_epochs: int = 10
    num_minibatches: int = 4
    use_valuenorm: bool = True
    # updates at the start in which only the critics learn: a warm-started actor (train.imitation_iters)
    # is then not pushed around by a fresh critic's advantages (0: the actor learns from the first update)
    critic_warmup_updates: int = 0
    # rollout
    num_envs: int = 16
    rollout_steps: int = 100  # RL steps per env per update (one navigation horizon)
    chunk_length: int = 10  # recurrent training chunks (data_chunk_length)
    # network
    hidden: int = 256
    # "bf16": the networks' forward and backward passes run in bfloat16 (float32 master weights cast
    # once per call; Adam state, ValueNorms and losses stay float32). About 1.8x faster training on
    # CPUs with AMX. "auto" (the default): bf16 on a GPU or a CPU with bf16 matrix units (AMX /
    # AVX512-BF16, detected from /proc/cpuinfo), fp32 elsewhere; resolved when a run is made and
    # recorded resolved. Learning parity: docs/performance.md (3 seeds x MAPPO, SEA-MAPPO).
    precision: str = "auto"
    # what the method sees and optimises (paper 3.6, Table 3)
    energy_obs: bool = False  # battery fields in the actor's observation (EA-MAPPO's energy-augmented obs)
    # battery fields in the centralised critic's global state: the paper's state (3.2) holds every
    # robot's battery and its critic "accesses global state, including ... battery levels" (4.4),
    # so standard MAPPO's critic sees them too; only the actor's observation differs (Table 3)
    critic_energy_obs: bool = True
    use_mask: bool = False  # masked softmax over the scenario's action mask (its `mask` may then not be "off")
    #: The scenario's `mask` when the user sets none (`--set env.mask=...` is the one setting).
    default_mask: ClassVar[str] = "off"
    w_task: float = 1.0
    w_energy: float = 0.0  # beta
    w_balance: float = 0.0  # gamma_b
    w_safety: float = 0.0  # alpha_s
    w_ready: float = 0.0
    w_deplete: float = 0.0  # lambda_d
    w_intervene: float = 0.0  # per replaced action (action replacement's penalty)

    def weights(self) -> dict[str, float]:
        return {t: getattr(self, f"w_{t}") for t in REWARD_TERMS}

    def traits(self) -> Traits:
        """What this arm is (algorithms/base.py, :class:`Traits`): a MAPPO variant masks its policy
        exactly when it applies the scenario's action mask."""
        return Traits(constraint="mask" if self.use_mask else "none", uses_mask=self.use_mask, uses_cost=False)

    def validate(self) -> None:
        for name in ("lr", "critic_lr", "adam_eps", "max_grad_norm", "clip", "huber_delta"):
            need(self, getattr(self, name) > 0, name, "> 0")
        need(self, 0 < self.gamma <= 1, "gamma", "in (0, 1]")
        need(self, 0 <= self.gae_lambda <= 1, "gae_lambda", "in [0, 1]")
        need(self, self.entropy_coef >= 0, "entropy_coef", ">= 0")
        need(self, self.value_coef > 0, "value_coef", "> 0")
        need(self, self.value_clip >= 0, "value_clip", ">= 0")
        need(self, self.critic_warmup_updates >= 0, "critic_warmup_updates", ">= 0")
        for name in ("ppo_epochs", "num_minibatches", "num_envs", "rollout_steps", "chunk_length", "hidden"):
            need(self, getattr(self, name) >= 1, name, ">= 1")
        need(self, self.rollout_steps % self.chunk_length == 0, "chunk_length", f"a divisor of rollout_steps ({self.rollout_steps})")
        chunks = self.num_envs * self.rollout_steps // self.chunk_length
        need(self, chunks % self.num_minibatches == 0, "num_minibatches",
             f"a divisor of num_envs * rollout_steps / chunk_length ({chunks}) so the batch splits evenly")
        need(self, self.precision in ("fp32", "bf16", "auto"), "precision", "'fp32', 'bf16' or 'auto'")


@dataclass(frozen=True)
class EAMAPPOConfig(MAPPOConfig):
    """EA-MAPPO: battery observation, energy and balance reward terms (beta 0.4, gamma_b 0.2)."""

    energy_obs: bool = True
    w_energy: float = 0.4
    w_balance: float = 0.2
    # beta and gamma_b (the paper's A.1 grid); the arms built on EA-MAPPO's reward adopt the tuned values
    tuning_space: ClassVar[dict] = {"w_energy": (0.05, 1.0, "linear"), "w_balance": (0.05, 0.6, "linear")}


@dataclass(frozen=True)
class SEAMAPPOConfig(EAMAPPOConfig):
    """SEA-MAPPO: EA-MAPPO + safety shaping + predictive action masking (paper 5.4, Table A1)."""

    w_safety: float = 0.85
    w_ready: float = 0.1
    w_deplete: float = 3.5
    use_mask: bool = True
    default_mask: ClassVar[str] = "paper"  # or env.mask=invariant
    # the paper's A.2 space (Table A1), b_mask from b_crit up (the simulator rejects a lower one)
    tuning_space: ClassVar[dict] = {"w_safety": (0.05, 1.0, "linear"), "w_ready": (0.01, 0.5, "linear"),
                                    "w_deplete": (0.5, 5.0, "linear"), "env.b_mask": (0.155, 0.50, "linear")}


@dataclass(frozen=True)
class ReplaceConfig(EAMAPPOConfig):
    """Action replacement (Krasowski et al., TMLR 2023): EA-MAPPO samples from its unmasked policy
    and the scenario's safety layer (the paper mask) replaces a rejected move by null. The policy
    learns from the action it sampled (to it, the replacement is part of the environment), so a
    penalty on interventions falls on the moves the layer rejects, not on null."""

    default_mask: ClassVar[str] = "paper"  # the scenario enforces it; use_mask stays False
    tuning_space: ClassVar[dict] = {}  # no parameter of its own (EA-MAPPO's weights are EA-MAPPO's to tune)

    def traits(self) -> Traits:
        return Traits(constraint="replacement", uses_mask=False, uses_cost=False)


@dataclass(frozen=True)
class ReplacePenaltyConfig(ReplaceConfig):
    """Action replacement plus a reward penalty per intervention of the safety layer (the variant
    Krasowski et al. found best on their tasks)."""

    w_intervene: float = 1.0
    tuning_space: ClassVar[dict] = {"w_intervene": (0.05, 5.0, "log")}


@dataclass(frozen=True)
class MAPPOLagConfig(EAMAPPOConfig):
    """EA-MAPPO's reward + a cost critic and a Lagrange multiplier on depletions (OmniSafe's factoring)."""

    # tolerated depletion events per robot per episode; the multiplier holds the fleet's episode cost
    # to N x this, so one setting means the same risk per robot at N = 4, 7 and 14
    cost_limit: float = 0.02
    lambda_init: float = 0.001
    # how the multiplier moves (algorithms/lagrange.py): "gradient" (a step proportional to the
    # violation: lambda_gain per unit of violation per robot-episode), "adam" (OmniSafe's: about
    # lambda_lr per update whatever the violation) or "fixed" (lambda_init throughout)
    lambda_rule: str = "gradient"
    lambda_rules: ClassVar[tuple] = LAMBDA_RULES
    lambda_gain: float = 1.0  # "gradient": lambda per update per depletion per robot-episode over the limit
    lambda_lr: float = 0.035  # "adam": Adam's learning rate (OmniSafe)
    lambda_upper: float = 100.0
    # the cost return's discount: 1.0 counts a depletion at step 90 as 1, as the constraint does (the
    # horizon is finite and the critic sees the time left); the reward's gamma discounts it to about 0.4
    cost_gamma: float = 1.0
    # "reward": the cost advantage divided by the reward advantage's standard deviation, so the policy
    # ascends the advantage of r - lambda c in one scale and lambda prices a depletion in reward units;
    # "none": centred only (OmniSafe's PPOLag beside a standardised A_r: lambda in units of that std)
    cost_scale: str = "reward"
    # the multiplier's own parameters (the cost limit is the constraint, not tuned)
    tuning_space: ClassVar[dict] = {"lambda_gain": (0.05, 10.0, "log"), "lambda_init": (0.0, 1.0, "linear")}
    #: What runs made before a field existed used (a run lacking the field is compared with this, not
    #: with today's default): the OmniSafe rule, the reward's discount, the centred cost advantage.
    legacy: ClassVar[dict] = {"lambda_rule": "adam", "cost_gamma": 0.99, "cost_scale": "none", "lambda_gain": 1.0}

    def traits(self) -> Traits:
        return Traits(constraint="lagrangian", uses_mask=self.use_mask, uses_cost=True)

    def validate(self) -> None:
        super().validate()
        need(self, self.cost_limit >= 0, "cost_limit", ">= 0")
        need(self, self.lambda_init >= 0, "lambda_init", ">= 0")
        need(self, self.lambda_lr > 0, "lambda_lr", "> 0")
        need(self, self.lambda_upper >= self.lambda_init, "lambda_upper", f">= lambda_init ({self.lambda_init})")
        need(self, self.lambda_rule in self.lambda_rules, "lambda_rule", f"one of {', '.join(self.lambda_rules)}")
        need(self, self.lambda_gain > 0, "lambda_gain", "> 0")
        need(self, 0 < self.cost_gamma <= 1, "cost_gamma", "in (0, 1]")
        need(self, self.cost_scale in COST_SCALES, "cost_scale", f"one of {', '.join(COST_SCALES)}")


@dataclass(frozen=True)
class MAPPOPIDLagConfig(MAPPOLagConfig):
    """PID Lagrangian (Stooke et al. 2020; safepo/OmniSafe CPPOPID defaults)."""

    pid_kp: float = 0.1
    pid_ki: float = 0.01
    pid_kd: float = 0.01
    pid_delay: int = 10
    pid_ema: float = 0.95
    tuning_space: ClassVar[dict] = {"pid_kp": (0.01, 1.0, "log"), "pid_ki": (0.001, 0.1, "log"),
                                    "pid_kd": (0.001, 0.1, "log"), "lambda_init": (0.0, 1.0, "linear")}
    lambda_rule: str = "pid"  # "pid" (Stooke et al.'s controller) or "fixed" (lambda_init throughout)
    lambda_rules: ClassVar[tuple] = ("pid", "fixed")
    legacy: ClassVar[dict] = {"cost_gamma": 0.99, "cost_scale": "none", "lambda_rule": "pid", "lambda_gain": 1.0}

    def validate(self) -> None:
        super().validate()
        for k in ("pid_kp", "pid_ki", "pid_kd"):
            need(self, getattr(self, k) >= 0, k, ">= 0")
        need(self, self.pid_delay >= 1, "pid_delay", ">= 1 (updates)")
        need(self, 0 <= self.pid_ema < 1, "pid_ema", "in [0, 1)")
