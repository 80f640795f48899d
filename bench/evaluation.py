"""The evaluation protocol: greedy rollouts of a policy from fixed test seeds (paper 6.2), used by
the trainer, the imitation warm start, ``fleetbench eval`` and the deploy checks alike."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

__all__ = ["evaluate_policy"]


def evaluate_policy(algo, env, seeds: list[int], per_episode: bool = False, progress=None) -> dict:
    """Greedy rollouts with ``algo.policy``: every test environment runs one episode from fixed seeds.
    Reports the mean of every episode metric, the return of ``algo.reward`` and the inference time
    (and with ``per_episode`` each episode's metrics and return, as lists)."""
    e = env.num_envs
    policy = algo.policy(e)
    result = env.reset(seed=seeds)
    finished = np.zeros(e, dtype=bool)
    ret = np.zeros(e)
    metrics: dict[str, np.ndarray] = {}
    t_act, n_act = 0.0, 0
    while not finished.all():
        t0 = time.perf_counter()
        actions = policy(result)
        t_act += time.perf_counter() - t0
        n_act += 1
        result = env.step(actions)
        if progress is not None:
            progress.update(n_act)
        ret += np.where(finished, 0.0, algo.reward(result.reward_terms).mean(axis=1))
        ep = result.info.get("episode")
        if ep is not None:
            new = ep["done"] & ~finished
            for k, v in ep.items():
                if k != "done":
                    metrics.setdefault(k, np.zeros(e))[new] = v[new]
            finished |= new
    # decentralised execution latency: one fleet (N robots) per call, as on the testbed
    one = _first_env(result)
    fleet_policy = algo.policy(1)
    t0 = time.perf_counter()
    for _ in range(30):
        fleet_policy(one)
    fleet_ms = 1e3 * (time.perf_counter() - t0) / 30
    out = {k: float(np.mean(v)) for k, v in metrics.items()}
    out["fleet_inference_ms_per_step"] = fleet_ms
    out["return"] = float(ret.mean())
    out["inference_ms_per_step"] = 1e3 * t_act / max(n_act, 1)  # whole batch of test envs, one RL step
    if per_episode:
        out["per_episode"] = {**{k: v.tolist() for k, v in metrics.items()}, "return": ret.tolist()}
    return out


def _first_env(result):
    """Environment 0 of a step result, as a result of one environment (mid-episode: no "done")."""
    return dataclasses.replace(result, obs=result.obs[:1], state=result.state[:1], action_mask=result.action_mask[:1],
                               info={"done": np.zeros(1, dtype=bool)})
