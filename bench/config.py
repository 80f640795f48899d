"""The trainer's settings: a dataclass of its own, so that ``fleetbench list`` reads them without
importing torch."""

from __future__ import annotations

from dataclasses import dataclass

from fleetbench.common import ConfigError

__all__ = ["TrainerConfig", "PROTOCOL_CADENCE"]

#: What the reproduction profiles, tuning studies and benchmarks set: evaluate exactly every
#: ``eval_every`` of the budget (their rules and objectives read the evaluations at that cadence).
PROTOCOL_CADENCE = {"train.eval_min_steps": "0"}


@dataclass(frozen=True)
class TrainerConfig:
    """Trainer settings (``--set train.KEY=VALUE``)."""

    eval_every: float = 0.01  # evaluate every this fraction of the training budget (paper: 1%)
    # ... but at least this many env steps apart (and always after the last update): a short run does
    # not spend a 64-episode evaluation on every update (ten of the paper's 1,600-step updates). 0:
    # exactly every eval_every, as the reproduction profiles and tuning studies run (PROTOCOL_CADENCE).
    # Ignored with early stopping, whose patience counts evaluations. Learning does not depend on it
    # (evaluations are greedy, in their own environments), so it is not part of a run's identity.
    eval_min_steps: int = 16_000
    eval_envs: int = 64  # separate greedy test environments (paper 6.2)
    eval_seed: int = 1_000_003  # test environments are seeded (seed + eval_seed), the same every evaluation
    checkpoint_every: int = 10  # updates between checkpoints (and always at the end)
    early_stop_threshold: float = 0.95
    early_stop_patience: int = 0  # > 0: stop after this many consecutive updates above the threshold (paper: 500)
    # 0 = auto: the cores this process may use (os.sched_getaffinity); an explicit value is capped
    # at them (a run matrix's workers run with 1 each)
    torch_threads: int = 0
    tensorboard: bool = False
    # also write updates.csv and evals.csv beside metrics.jsonl (rewritten from it at every checkpoint)
    csv: bool = False
    # warm start (bench/imitation.py): DAgger iterations of the scenario's scripted policy into the
    # actor before the RL phase; 0 = none. The teacher's env steps are logged, not counted in the budget.
    imitation_iters: int = 0
    imitation_rollouts: int = 4  # rollouts of num_envs x rollout_steps env steps per iteration
    imitation_minibatches: int = 100  # Adam steps per iteration, on sequences drawn from all data so far
    imitation_batch: int = 64  # sequences (of rollout_steps steps) per minibatch
    imitation_lr: float = 1e-3

    def validate(self) -> None:
        if not 0 < self.eval_every <= 1:
            raise ConfigError(f"train.eval_every: must be in (0, 1], got {self.eval_every!r}")
        if self.eval_min_steps < 0:
            raise ConfigError(f"train.eval_min_steps: must be >= 0 (0 = exactly every eval_every), got {self.eval_min_steps!r}")
        for k in ("eval_envs", "checkpoint_every"):
            if getattr(self, k) < 1:
                raise ConfigError(f"train.{k}: must be >= 1, got {getattr(self, k)!r}")
        if self.torch_threads < 0:
            raise ConfigError(f"train.torch_threads: must be >= 0 (0 = auto), got {self.torch_threads!r}")
        if self.eval_seed < 0:
            raise ConfigError(f"train.eval_seed: must be >= 0, got {self.eval_seed!r}")
        if not 0 < self.early_stop_threshold <= 1:
            raise ConfigError(f"train.early_stop_threshold: must be in (0, 1], got {self.early_stop_threshold!r}")
        if self.early_stop_patience < 0:
            raise ConfigError(f"train.early_stop_patience: must be >= 0, got {self.early_stop_patience!r}")
        if self.imitation_iters < 0:
            raise ConfigError(f"train.imitation_iters: must be >= 0, got {self.imitation_iters!r}")
        for k in ("imitation_rollouts", "imitation_minibatches", "imitation_batch"):
            if getattr(self, k) < 1:
                raise ConfigError(f"train.{k}: must be >= 1, got {getattr(self, k)!r}")
        if not self.imitation_lr > 0:
            raise ConfigError(f"train.imitation_lr: must be > 0, got {self.imitation_lr!r}")
