"""Warm start by imitation: DAgger (Ross, Gordon and Bagnell 2011) of a scenario's scripted policy.

Why: at N = 14 the recurrent actor, which does not observe its teammates (paper 3.2), learns from
the reward alone to 0.82-0.90 goal completion in 640,000 env steps and stays there, while the
scripted go-to-goal reaches 0.985. Plain behaviour cloning of the script stalls at the same level:
the actor only ever sees the teacher's own states and drifts off them (0.81-0.88). DAgger lets the
learner drive and asks the teacher what it would have done in the learner's states.

One iteration: ``imitation_rollouts`` rollouts of ``num_envs x rollout_steps`` env steps, in
which each environment follows the teacher with probability ``0.5 ** iteration`` (iteration 0:
the teacher alone) and the greedy learner otherwise, while the teacher labels every step; then
``imitation_minibatches`` Adam steps of cross-entropy on minibatches of whole stored sequences
drawn from everything collected so far, each from the hidden state the learner had before it
(stale after an update, as in PPO's recurrent chunks). After each iteration the learner is evaluated greedily
on the run's own test environments and a ``kind: "imitation"`` row is logged.

The teacher is the scenario's ``scripted_policy(seed)`` (scenarios/base.py), run in shadow on
the learner's states; it is stateful (its deadlock detours), so it must see every step. The
imitation uses its own environments and generators: with ``imitation_iters = 0`` a run is
bitwise the run it was before this existed, and with it the RL phase starts from the same
environment and sampling state, only the actor differs.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from fleetbench import scenarios
from fleetbench.common import ConfigError

from .evaluation import evaluate_policy

#: Offset of the imitation environments' seed from the run's seed (not the RL or test envs').
IMITATION_SEED = 2_000_003


def check_supported(spec, env, algo) -> None:
    """The one-line error when a run asks for imitation its scenario or algorithm cannot give."""
    if getattr(env, "scripted_policy", None) is None:
        raise ConfigError(f"train.imitation_iters: scenario {spec.scenario!r} has no scripted_policy to imitate")
    for need in ("imitation_loss", "act_streams", "reset_hidden", "view", "actor"):
        if not hasattr(algo, need):
            raise ConfigError(f"train.imitation_iters: algorithm {spec.algo!r} has no {need} (imitation needs "
                              f"MAPPO's actor interface)")


def dagger(spec, algo, eval_env, eval_seeds: list[int], log, echo) -> int:
    """Run ``spec.trainer_cfg.imitation_iters`` DAgger iterations on ``algo``'s actor in place.
    ``log(row)`` writes a metrics row. Returns the teacher's env steps."""

    tc, cfg = spec.trainer_cfg, spec.algo_cfg
    env = scenarios.make(spec.scenario, num_envs=cfg.num_envs, seed=spec.seed + IMITATION_SEED,
                         **spec.env_overrides)
    check_supported(spec, env, algo)
    e, n, a = env.num_envs, env.num_agents, env.spec.num_actions
    t_len = algo.rollout_length
    gen = torch.Generator().manual_seed(spec.seed)
    rng = np.random.default_rng(spec.seed + IMITATION_SEED)
    opt = torch.optim.Adam(algo.actor.parameters(), lr=tc.imitation_lr, eps=cfg.adam_eps)
    teacher = env.scripted_policy(seed=spec.seed)
    # each [B, T, ...] (B = E * N streams); "h0" [B, H]: the learner's hidden state before the sequence
    store: dict[str, list[torch.Tensor]] = {"obs": [], "mask": [], "starts": [], "labels": [], "h0": []}
    result = env.reset()
    starts = np.ones(e, dtype=bool)
    algo.reset_hidden(e * n)
    t0, env_steps = time.perf_counter(), 0
    for it in range(tc.imitation_iters):
        beta = 0.5**it
        for _ in range(tc.imitation_rollouts):
            obs_t, mask_t, st_t, lab_t = [], [], [], []
            h0 = None
            for _ in range(t_len):
                labels = teacher(env, result.action_mask)  # [E, N]; the teacher sees every step
                obs, state = algo.view(result.obs, result.state)  # [E*N, obs]
                mask = torch.from_numpy(result.action_mask.reshape(e * n, a))
                st = torch.from_numpy(np.repeat(starts, n).astype(np.float32))  # [E*N]
                out = algo.act_streams(obs, state, mask.to(algo.device), st.to(algo.device), deterministic=True)
                learner = out["actions"].cpu().numpy().reshape(e, n)
                if h0 is None:
                    h0 = out["h_actor"].cpu()
                follow = rng.random((e, 1)) < beta  # [E, 1]: this env follows the teacher this step
                obs_t.append(obs.cpu()), mask_t.append(mask), st_t.append(st)
                lab_t.append(torch.from_numpy(labels.reshape(e * n)))
                result = env.step(np.where(follow, labels, learner))
                starts = result.info["done"].copy()
            for k, seq in zip(("obs", "mask", "starts", "labels"), (obs_t, mask_t, st_t, lab_t)):
                store[k].append(torch.stack(seq, 1))  # [E*N, T, ...]
            store["h0"].append(h0)
            env_steps += e * t_len
        data = {k: torch.cat(v) for k, v in store.items()}
        size = data["obs"].shape[0]
        loss_sum = acc_sum = 0.0
        for _ in range(tc.imitation_minibatches):
            idx = torch.randint(size, (min(tc.imitation_batch, size),), generator=gen)
            batch = {k: v[idx].to(algo.device) for k, v in data.items()}
            loss, acc = algo.imitation_loss(batch["obs"], batch["mask"], batch["starts"], batch["labels"], batch["h0"])
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(algo.actor.parameters(), cfg.max_grad_norm)
            opt.step()
            loss_sum += float(loss.detach())
            acc_sum += float(acc)
        last = evaluate_policy(algo, eval_env, eval_seeds)
        k = tc.imitation_minibatches
        row = {"kind": "imitation", "iteration": it + 1, "beta": beta, "teacher_env_steps": env_steps,
               "sequences": size, "loss": loss_sum / k, "accuracy": acc_sum / k,
               "wall_s": time.perf_counter() - t0, **last}
        log(row)
        headline = env.spec.headline_metrics[0]
        echo(f"imitation {it + 1}/{tc.imitation_iters}: accuracy {row['accuracy']:.3f}, "
             f"greedy {headline} {last[headline]:.3f}")
    return env_steps
