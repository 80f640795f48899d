"""``fleetbench advantages --run RUN``: where a constrained run's cost signal reaches its policy.

A Lagrangian arm that never meets its limit is either priced too low (its multiplier is still
small) or its cost signal does not reach the policy (the cost advantage does not tell a move that
depletes from a hold, or the reward side drowns it). One on-policy rollout from the run's newest
checkpoint, continued from the checkpointed environments, answers which: its advantages, as the
policy loss sees them, by the acting robot's battery margin above b_crit and by its action.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from fleetbench.common import ConfigError

#: Battery margins above b_crit (fractions of capacity) that bound the bands: [0, 0.01), ...
MARGINS = (0.01, 0.03, 0.06)


def advantage_bands(run_dir: str | Path, margins: tuple[float, ...] = MARGINS, device: str = "cpu") -> dict:
    from fleetbench.algorithms.core import compute_gae

    from .policy_io import load_policy
    from .trainer import _collect, build

    spec, algo, ck = load_policy(run_dir, device)
    if not algo.uses_cost:
        raise ConfigError(f"run: {run_dir} is a {spec.algo} run, which has no cost critic (a Lagrangian arm has one)")
    env, _ = build(spec, device)
    env.set_state(ck["env"])
    # the checkpoint holds the hidden states and episode starts: the rollout training would have collected next
    state = {"result": env.current(), "ep_return": np.zeros(env.num_envs), "counters": {"cum_depletions": 0}}
    battery, acting = [], []  # [T, E, N] at each decision
    act = algo.act

    def recording_act(result):
        battery.append(env.battery.copy())
        acting.append(~(env.parked | env.lost))
        return act(result)

    algo.act = recording_act
    _collect(algo, env, state)
    algo.act = act
    seen = {}

    def decompose(buf, last_value, last_cost_value):  # in place of the PPO step: nothing is trained
        c = algo.cfg
        adv_r, _ = compute_gae(buf.rewards, buf.values, buf.terminated, buf.truncated, buf.boot, last_value,
                               c.gamma, c.gae_lambda)
        adv_c, _ = compute_gae(buf.costs, buf.cost_values, buf.terminated, buf.truncated, buf.cost_boot,
                               last_cost_value, c.gamma, c.gae_lambda)
        a_r, a_c = algo.normalize_advantage(adv_r), algo.cost_advantage(adv_c)
        seen.update(raw_r=adv_r, a_r=a_r, a_c=a_c, comb=algo.policy_advantage(a_r, a_c), actions=buf.actions)
        return {}

    algo.ppo_update = decompose
    algo.update(state["result"])
    del algo.ppo_update
    t, b = seen["a_r"].shape
    margin = torch.from_numpy(np.stack(battery).reshape(t, b) - env.config.b_crit)
    on = torch.from_numpy(np.stack(acting).reshape(t, b))
    lam = float(algo.multiplier.value)
    edges = (-np.inf, *margins, np.inf)
    bands = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = on & (margin >= lo) & (margin < hi)
        row = {"margin": [None if np.isinf(lo) else lo, None if np.isinf(hi) else hi], "samples": int(sel.sum()),
               "p_null": float((seen["actions"][sel] == 0).float().mean()) if sel.any() else None}
        for name, which in (("null", seen["actions"] == 0), ("move", seen["actions"] != 0)):
            s = sel & which
            row[name] = ({"samples": int(s.sum()), **{k: float(seen[k][s].mean()) for k in ("a_r", "a_c", "comb")}}
                         if s.any() else {"samples": 0})
        bands.append(row)
    flat = lambda k: seen[k].flatten().double().numpy()  # noqa: E731
    return {"run": str(run_dir), "algo": spec.algo, "scenario": spec.scenario, "update": ck["counters"]["update"],
            "lambda": lam, "entropy_coef": float(algo.entropy_coef_now()), "samples": int(on.sum()),
            "std": {"raw_reward_advantage": float(flat("raw_r").std()), "reward_advantage": float(flat("a_r").std()),
                    "cost_advantage": float(flat("a_c").std()), "lambda_cost_advantage": lam * float(flat("a_c").std()),
                    "policy_advantage": float(flat("comb").std())},
            "corr_policy_advantage_with_minus_cost": float(np.corrcoef(flat("comb"), -flat("a_c"))[0, 1]),
            "bands": bands,
            "note": "a_r: the standardised reward advantage; a_c: the cost advantage as the policy sees it; comb: "
                    "the policy's advantage (A_r - lambda A_c) / (1 + lambda); bands by battery margin above b_crit, "
                    "acting robots only"}
