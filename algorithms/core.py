"""Recurrent MAPPO: networks, ValueNorm, rollout buffer, GAE, the PPO update (REFERENCE 4).

Shapes: ``T`` rollout steps, ``E`` environments, ``N`` agents, ``B = E * N`` agent streams
(parameter sharing: every agent is one stream of the same actor and critic), ``H`` hidden size,
``L`` training chunk length, ``C = B * T / L`` chunks.

Variants override small hooks rather than copying this file:

- ``uses_cost`` (class attribute): also train a cost critic and keep cost advantages;
- ``policy_advantage(adv_r, adv_c)``: what the policy loss maximises;
- ``after_rollout(episode_costs)``: once per iteration, e.g. a Lagrange multiplier update.

Reward weights, the battery observation and the mask are config fields (``config.py``), so
EA-MAPPO and SEA-MAPPO are MAPPO with other configs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from common.hardware import resolve_precision

from .base import Algorithm, Policy
from .config import MAPPOConfig
from .registry import register_algorithm

__all__ = ["MAPPO", "RecurrentPolicy", "RecurrentNet", "ValueNorm", "RolloutBuffer", "compute_gae", "masked_categorical"]


# --- networks -----------------------------------------------------------------------------------

def _ortho(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class RecurrentNet(nn.Module):
    """Input -> Dense(H) -> ReLU -> GRU(H) -> Dense(H) -> ReLU -> Dense(out) (paper 5.1).

    Training chunks may contain an episode start (``starts``) where the hidden state must be
    reset. ``sequence`` runs the fused ``nn.GRU`` over the segments between such positions and
    resets the affected rows in between, so a chunk without starts is a single fused call.
    """

    def __init__(self, in_dim: int, hidden: int, out_dim: int, out_gain: float, bf16: bool = False):
        super().__init__()
        self.hidden = hidden
        self.bf16 = bf16  # matmuls in bfloat16 under autocast; outputs and hidden states come back float32
        self.inp = _ortho(nn.Linear(in_dim, hidden), math.sqrt(2))
        self.gru = nn.GRU(hidden, hidden, batch_first=True)
        for name, p in self.gru.named_parameters():
            if name.startswith("weight"):
                nn.init.orthogonal_(p)
            else:
                nn.init.zeros_(p)
        self.mid = _ortho(nn.Linear(hidden, hidden), math.sqrt(2))
        self.out = _ortho(nn.Linear(hidden, out_dim), out_gain)

    def _autocast(self, x: torch.Tensor):
        return torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=self.bf16)

    def step(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step: x [B, D], h [B, H] (already reset where an episode starts) -> (out [B, out], h')."""
        with self._autocast(x):
            y, h = self.gru(torch.relu(self.inp(x))[:, None], h[None])
            out = self.out(torch.relu(self.mid(y[:, 0])))
        return out.float(), h[0].float()

    def sequence(self, x: torch.Tensor, h0: torch.Tensor, starts: torch.Tensor) -> torch.Tensor:
        """x [C, L, D], h0 [C, H], starts [C, L] (1 where an episode starts) -> out [C, L, out]."""
        with self._autocast(x):
            return self._sequence(x, h0, starts).float()

    def _sequence(self, x: torch.Tensor, h0: torch.Tensor, starts: torch.Tensor) -> torch.Tensor:
        z = torch.relu(self.inp(x))
        l = x.shape[1]
        cuts = [0] + [t for t in range(1, l) if bool(starts[:, t].any())] + [l]
        h = (h0 * (1.0 - starts[:, 0:1]))[None]
        ys = []
        for a, b in zip(cuts[:-1], cuts[1:]):
            if a > 0:
                h = h * (1.0 - starts[:, a])[None, :, None]
            y, h = self.gru(z[:, a:b], h)
            ys.append(y)
        y = torch.cat(ys, dim=1) if len(ys) > 1 else ys[0]
        return self.out(torch.relu(self.mid(y)))


def masked_categorical(logits: torch.Tensor, mask: torch.Tensor | None):
    """(log_probs, probs) of a softmax restricted to the valid actions (mask True).

    Invalid actions get a logit of -1e9, so their probability underflows to exactly 0 and they add
    nothing to the entropy, while every gradient stays finite (a -inf fill makes 0 * -inf = NaN in
    the entropy's backward pass). A row with no valid action is a bug upstream (the simulator
    never produces one): it raises instead of silently sampling an invalid action.
    """
    if mask is not None:
        if not bool(mask.any(dim=-1).all()):
            raise ValueError("action_mask: a row has no valid action (null must always be allowed)")
        logits = logits.masked_fill(~mask, -1e9)
    logp = torch.log_softmax(logits, dim=-1)
    return logp, logp.exp()


def entropy_of(logp: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    return -(p * logp).sum(-1)


class ValueNorm(nn.Module):
    """Debiased running mean / variance of the value targets (MAPPO's ValueNorm)."""

    def __init__(self, beta: float = 0.99999, eps: float = 1e-5, var_floor: float = 1e-2):
        super().__init__()
        self.beta, self.eps, self.var_floor = beta, eps, var_floor
        self.register_buffer("mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean_sq", torch.zeros((), dtype=torch.float64))
        self.register_buffer("debias", torch.zeros((), dtype=torch.float64))

    def _stats(self):
        mean = self.mean / self.debias.clamp(min=self.eps)
        var = (self.mean_sq / self.debias.clamp(min=self.eps) - mean**2).clamp(min=self.var_floor)
        return mean, var

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.double()
        self.mean.mul_(self.beta).add_((1 - self.beta) * x.mean())
        self.mean_sq.mul_(self.beta).add_((1 - self.beta) * (x**2).mean())
        self.debias.mul_(self.beta).add_(1 - self.beta)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, var = self._stats()
        return ((x.double() - mean) / var.sqrt()).to(x.dtype)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, var = self._stats()
        return (x.double() * var.sqrt() + mean).to(x.dtype)


class _Identity(nn.Module):
    def update(self, x):
        pass

    def normalize(self, x):
        return x

    def denormalize(self, x):
        return x


# --- rollout storage and GAE -------------------------------------------------------------------

@dataclass
class RolloutBuffer:
    """One iteration of experience, ``[T, B, ...]`` tensors (B = E * N agent streams)."""

    obs: torch.Tensor
    state: torch.Tensor
    mask: torch.Tensor  # [T, B, A] bool
    starts: torch.Tensor  # [T, B] 1.0 where an episode starts at this step
    h_actor: torch.Tensor  # [T, B, H] hidden before processing step t (already reset)
    h_critic: torch.Tensor
    actions: torch.Tensor  # [T, B] long
    logp: torch.Tensor
    values: torch.Tensor  # de-normalised
    rewards: torch.Tensor
    terminated: torch.Tensor  # [T, B] 1.0 where the episode terminated after step t
    truncated: torch.Tensor
    boot: torch.Tensor  # V(final state) where truncated
    costs: torch.Tensor
    cost_values: torch.Tensor
    cost_boot: torch.Tensor
    h_cost: torch.Tensor
    t: int = 0

    @classmethod
    def allocate(cls, t: int, b: int, obs_dim: int, state_dim: int, actions: int, hidden: int, device) -> "RolloutBuffer":
        z = lambda *s, dtype=torch.float32: torch.zeros(*s, dtype=dtype, device=device)  # noqa: E731
        return cls(z(t, b, obs_dim), z(t, b, state_dim), z(t, b, actions, dtype=torch.bool), z(t, b),
                   z(t, b, hidden), z(t, b, hidden), z(t, b, dtype=torch.long), z(t, b), z(t, b), z(t, b),
                   z(t, b), z(t, b), z(t, b), z(t, b), z(t, b), z(t, b), z(t, b, hidden))

    def add(self, **fields) -> None:
        for k, v in fields.items():
            getattr(self, k)[self.t] = v
        self.t += 1


def compute_gae(rewards, values, terminated, truncated, boot, last_value, gamma: float, lam: float):
    """GAE over [T, B] tensors. A finished episode bootstraps from ``boot``: V(final state) on
    truncation, the terminal value on termination (0 unless the method says otherwise).

    ``last_value [B]`` is the value of the state after the rollout (for the unfinished episodes).
    Returns ``(advantages, returns)``.
    """
    t_len = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    gae = torch.zeros_like(last_value)
    for t in reversed(range(t_len)):
        done = torch.clamp(terminated[t] + truncated[t], max=1.0)
        nxt = last_value if t == t_len - 1 else values[t + 1]
        nxt = torch.where(done > 0, boot[t], nxt)
        delta = rewards[t] + gamma * nxt - values[t]
        gae = delta + gamma * lam * (1.0 - done) * gae
        adv[t] = gae
    return adv, adv + values


def _huber(x: torch.Tensor, delta: float) -> torch.Tensor:
    a = x.abs()
    return torch.where(a <= delta, 0.5 * x**2, delta * (a - 0.5 * delta))


# --- the algorithm ------------------------------------------------------------------------------

@register_algorithm("mappo", MAPPOConfig)
class MAPPO(Algorithm):
    """Recurrent MAPPO with a shared GRU actor and a centralised GRU critic.

    The trainer's view is :class:`algorithms.base.Algorithm`; inside, ``act`` samples for all
    B = E * N agent streams and remembers what the update needs, ``observe`` stores the transition
    with its bootstrap value (V(final state) on truncation, :meth:`terminal_value` on termination)
    and tracks episode starts for the hidden-state resets, and ``update`` runs GAE and PPO.
    """

    uses_cost = False
    #: Per-step bonuses that a success-terminated (absorbing) state keeps paying: see terminal_value.
    SURVIVAL_TERMS = ("safety", "ready")

    def __init__(self, cfg: MAPPOConfig, spec, num_envs: int, device: str = "cpu", seed: int = 0):
        super().__init__(cfg, spec, num_envs, device, seed)
        self.device = torch.device(device)
        drop = () if cfg.energy_obs else spec.energy_fields
        self._obs_cols, self._state_cols = spec.columns("obs", drop), spec.columns("state", drop)
        o, c = self.inputs(np.zeros((1, 1, spec.obs_dim), np.float32), np.zeros((1, 1, spec.state_dim), np.float32))
        self.obs_dim, self.state_dim = o.shape[-1], c.shape[-1]
        torch.manual_seed(seed)
        self.gen = torch.Generator(device="cpu").manual_seed(seed)
        h = cfg.hidden
        # "auto" is normally resolved (and recorded) by the trainer; an algorithm built directly resolves it here
        bf16 = resolve_precision(cfg.precision, str(self.device)) == "bf16"
        self.actor = RecurrentNet(self.obs_dim, h, self.num_actions, 0.01, bf16).to(self.device)
        self.critic = RecurrentNet(self.state_dim, h, 1, 1.0, bf16).to(self.device)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr, eps=cfg.adam_eps)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, eps=cfg.adam_eps)
        self.value_norm = (ValueNorm() if cfg.use_valuenorm else _Identity()).to(self.device)
        if self.uses_cost:
            self.cost_critic = RecurrentNet(self.state_dim, h, 1, 1.0, bf16).to(self.device)
            self.cost_opt = torch.optim.Adam(self.cost_critic.parameters(), lr=cfg.critic_lr, eps=cfg.adam_eps)
            self.cost_norm = (ValueNorm() if cfg.use_valuenorm else _Identity()).to(self.device)
        self.h_actor = self.h_critic = self.h_cost = None
        self._starts = np.ones(num_envs, dtype=bool)  # [E] the next observation starts an episode
        self._buf: RolloutBuffer | None = None
        self._step: dict | None = None  # what act() saw and chose, for observe()

    # --- what the method sees and optimises ---------------------------------------------------
    def reward(self, terms: dict[str, np.ndarray]) -> np.ndarray:
        """Weighted sum of the scenario's reward terms [E, N] (weights from the config), float64."""
        total = 0.0
        for name, w in self.cfg.weights().items():
            if w and name in terms:
                total = total + w * terms[name]
        return np.asarray(total, dtype=np.float64)

    def view(self, obs: np.ndarray, state: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Actor input and critic input [B, D] from the simulator's [E, N, D] arrays.

        Without ``energy_obs`` the spec's energy fields (navigation: own battery, the fleet's
        batteries) are dropped by name.
        """
        obs, state = self.inputs(obs, state)
        b = obs.shape[0] * obs.shape[1]
        return (torch.from_numpy(np.ascontiguousarray(obs.reshape(b, -1), dtype=np.float32)).to(self.device),
                torch.from_numpy(np.ascontiguousarray(state.reshape(b, -1), dtype=np.float32)).to(self.device))

    def inputs(self, obs: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The actor's and the critic's inputs [E, N, D] from the scenario's obs and state (a hook:
        IPPO, for example, gives its critic the observation instead of the global state)."""
        if not self.cfg.energy_obs:
            return obs[..., self._obs_cols], state[..., self._state_cols]
        return obs, state

    def policy_mask(self, action_mask: np.ndarray) -> torch.Tensor | None:
        if not self.cfg.use_mask:
            return None
        return torch.from_numpy(action_mask.reshape(-1, self.num_actions)).to(self.device)

    def _stream_starts(self, starts_env: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.repeat(starts_env, self.num_agents).astype(np.float32)).to(self.device)

    # --- the training interface (algorithms/base.py) --------------------------------------------
    def begin(self, result) -> None:
        self.reset_hidden(self.num_envs * self.num_agents)
        self._starts = np.ones(self.num_envs, dtype=bool)

    def act(self, result) -> np.ndarray:
        e, n = result.obs.shape[:2]
        if self._buf is None:
            self._buf = RolloutBuffer.allocate(self.cfg.rollout_steps, e * n, self.obs_dim, self.state_dim,
                                               self.num_actions, self.cfg.hidden, self.device)
        obs, state = self.view(result.obs, result.state)
        starts = self._stream_starts(self._starts)
        out = self.act_streams(obs, state, self.policy_mask(result.action_mask), starts)
        self._step = {"obs": obs, "state": state, "mask": result.action_mask, "starts": starts, "out": out}
        return out["actions"].cpu().numpy().reshape(e, n)

    def observe(self, result) -> np.ndarray:
        """Store the transition that ``act`` started; returns its rewards [E, N] (float32)."""
        st, info = self._step, result.info
        out = st["out"]
        b = st["obs"].shape[0]
        n = self.num_agents
        rew = self.reward(result.reward_terms).astype(np.float32)
        boot = torch.zeros(b, device=self.device)
        cboot = torch.zeros(b, device=self.device)
        if result.truncated.any():
            _, fstate = self.view(info["final_obs"], info["final_state"])
            v, c = self.values_of(fstate)
            tr = torch.from_numpy(np.repeat(result.truncated, n)).to(self.device)
            boot = torch.where(tr, v, boot)
            if c is not None:
                cboot = torch.where(tr, c, cboot)
        if result.terminated.any():
            tv = self.terminal_value(result.reward_terms, self.spec.horizon - info["episode"]["length"])
            term = torch.from_numpy(np.repeat(result.terminated, n)).to(self.device)
            boot = torch.where(term, torch.from_numpy(tv.reshape(b)).to(self.device), boot)
        self._buf.add(obs=st["obs"], state=st["state"], mask=torch.from_numpy(st["mask"].reshape(b, -1)).to(self.device),
                      starts=st["starts"], h_actor=out["h_actor"], h_critic=out["h_critic"], actions=out["actions"],
                      logp=out["logp"], values=out["values"], rewards=torch.from_numpy(rew.reshape(b)).to(self.device),
                      terminated=torch.from_numpy(np.repeat(result.terminated, n).astype(np.float32)).to(self.device),
                      truncated=torch.from_numpy(np.repeat(result.truncated, n).astype(np.float32)).to(self.device),
                      boot=boot, costs=torch.from_numpy(result.cost.reshape(b).astype(np.float32)).to(self.device),
                      cost_values=out.get("cost_values", torch.zeros(b)), cost_boot=cboot,
                      h_cost=out.get("h_cost", torch.zeros(b, self.cfg.hidden)))
        self._starts = info["done"].copy()
        self._step = None
        return rew

    def update(self, result) -> dict:
        """PPO on the stored rollout; ``result`` is the state after it (bootstraps the unfinished episodes)."""
        _, state = self.view(result.obs, result.state)
        keep = (1.0 - self._stream_starts(self._starts))[:, None]
        h_c, h_k = self.h_critic, self.h_cost
        self.h_critic = self.h_critic * keep
        if self.uses_cost:
            self.h_cost = self.h_cost * keep
        last_v, last_c = self.values_of(state)
        self.h_critic, self.h_cost = h_c, h_k
        buf, self._buf = self._buf, None
        return self.ppo_update(buf, last_v, last_c)

    def policy(self, num_envs: int) -> "RecurrentPolicy":
        return RecurrentPolicy(self, num_envs)

    # --- acting ------------------------------------------------------------------------------
    def reset_hidden(self, b: int) -> None:
        z = lambda: torch.zeros(b, self.cfg.hidden, device=self.device)  # noqa: E731
        self.h_actor, self.h_critic = z(), z()
        self.h_cost = z() if self.uses_cost else None

    @torch.no_grad()
    def act_streams(self, obs: torch.Tensor, state: torch.Tensor, mask: torch.Tensor | None, starts: torch.Tensor,
                    deterministic: bool = False) -> dict:
        """One step for all B streams. ``starts [B]`` resets the hidden states first."""
        keep = (1.0 - starts).unsqueeze(-1)
        self.h_actor = self.h_actor * keep
        self.h_critic = self.h_critic * keep
        out = {"h_actor": self.h_actor, "h_critic": self.h_critic}
        logits, self.h_actor = self.actor.step(obs, self.h_actor)
        logp_all, p = masked_categorical(logits, mask)
        if deterministic:
            a = torch.argmax(logp_all, dim=-1)
        else:
            a = torch.multinomial(p.cpu(), 1, generator=self.gen)[:, 0].to(self.device)
        out["actions"] = a
        out["logp"] = logp_all.gather(-1, a[:, None])[:, 0]
        if not deterministic:
            v, self.h_critic = self.critic.step(state, self.h_critic)
            out["values"] = self.value_norm.denormalize(v[:, 0])
            if self.uses_cost:
                self.h_cost = self.h_cost * keep
                out["h_cost"] = self.h_cost
                c, self.h_cost = self.cost_critic.step(state, self.h_cost)
                out["cost_values"] = self.cost_norm.denormalize(c[:, 0])
        return out

    @torch.no_grad()
    def values_of(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """V (and V_c) of ``state`` with the current hidden states, without advancing them."""
        v, _ = self.critic.step(state, self.h_critic)
        c = None
        if self.uses_cost:
            cv, _ = self.cost_critic.step(state, self.h_cost)
            c = self.cost_norm.denormalize(cv[:, 0])
        return self.value_norm.denormalize(v[:, 0]), c

    # --- hooks for variants --------------------------------------------------------------------
    def terminal_value(self, terms: dict[str, np.ndarray], steps_left: np.ndarray) -> np.ndarray:
        """Value of a success-terminated episode's final state [E, N] (``steps_left [E]`` to the horizon).

        0 for plain termination. With positive per-step survival bonuses (SEA-MAPPO's safety and
        readiness terms) and ``survival_bonus_to_horizon``, the terminal state is valued as an
        absorbing state that keeps paying them: bonus * (1 - gamma^k) / (1 - gamma).
        """
        cfg = self.cfg
        weights = cfg.weights()
        bonus = 0.0
        for name in self.SURVIVAL_TERMS:
            if weights.get(name) and name in terms:
                bonus = bonus + weights[name] * terms[name]
        bonus = np.asarray(bonus, dtype=np.float64)
        if not cfg.survival_bonus_to_horizon or not np.any(bonus):
            return np.zeros(np.shape(terms["task"]), dtype=np.float32)
        g = cfg.gamma
        k = np.asarray(steps_left, dtype=np.float64)[:, None]
        factor = k if g == 1.0 else (1.0 - g**k) / (1.0 - g)
        return (bonus * factor).astype(np.float32)

    def policy_advantage(self, adv_r: torch.Tensor, adv_c: torch.Tensor | None) -> torch.Tensor:
        return adv_r

    def after_rollout(self, episode_costs: list[float]) -> dict:
        return {}

    # --- the update ----------------------------------------------------------------------------
    def _chunks(self, x: torch.Tensor) -> torch.Tensor:
        """[T, B, ...] -> [C, L, ...] with chunks of one stream's consecutive steps."""
        t, b, rest = x.shape[0], x.shape[1], x.shape[2:]
        l = self.cfg.chunk_length
        return x.transpose(0, 1).reshape(b * (t // l), l, *rest)

    def _value_loss(self, net, norm, h0, state, starts, old_values, returns) -> torch.Tensor:
        cfg = self.cfg
        v = net.sequence(state, h0, starts)[..., 0]
        old_n = norm.normalize(old_values)
        ret_n = norm.normalize(returns)
        v_clip = old_n + (v - old_n).clamp(-cfg.value_clip, cfg.value_clip)
        return torch.max(_huber(v - ret_n, cfg.huber_delta), _huber(v_clip - ret_n, cfg.huber_delta)).mean()

    def ppo_update(self, buf: RolloutBuffer, last_value: torch.Tensor, last_cost_value: torch.Tensor | None) -> dict:
        cfg = self.cfg
        adv_r, ret = compute_gae(buf.rewards, buf.values, buf.terminated, buf.truncated, buf.boot, last_value,
                                 cfg.gamma, cfg.gae_lambda)
        self.value_norm.update(ret)
        adv_r = (adv_r - adv_r.mean()) / (adv_r.std() + 1e-8)
        adv_c = ret_c = None
        if self.uses_cost:
            adv_c, ret_c = compute_gae(buf.costs, buf.cost_values, buf.terminated, buf.truncated, buf.cost_boot,
                                       last_cost_value, cfg.gamma, cfg.gae_lambda)
            self.cost_norm.update(ret_c)
            adv_c = (adv_c - adv_c.mean()) / (adv_c.std() + 1e-8)
        adv = self.policy_advantage(adv_r, adv_c)

        ch = self._chunks
        obs, state, mask, starts = ch(buf.obs), ch(buf.state), ch(buf.mask), ch(buf.starts)
        actions, old_logp, old_v, rets, advs = ch(buf.actions), ch(buf.logp), ch(buf.values), ch(ret), ch(adv)
        h_a, h_c = ch(buf.h_actor)[:, 0], ch(buf.h_critic)[:, 0]
        if self.uses_cost:
            old_cv, rets_c, h_k = ch(buf.cost_values), ch(ret_c), ch(buf.h_cost)[:, 0]
        n_chunks = obs.shape[0]
        per = n_chunks // cfg.num_minibatches
        stats = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "approx_kl": 0.0, "clip_frac": 0.0,
                 "first_minibatch_max_logp_diff": None}
        if self.uses_cost:
            stats["cost_value_loss"] = 0.0
        n_steps = 0
        for epoch in range(cfg.ppo_epochs):
            perm = torch.randperm(n_chunks, generator=self.gen).to(self.device)
            for k in range(cfg.num_minibatches):
                idx = perm[k * per:(k + 1) * per]
                logits = self.actor.sequence(obs[idx], h_a[idx], starts[idx])
                logp_all, p = masked_categorical(logits, mask[idx] if cfg.use_mask else None)
                logp = logp_all.gather(-1, actions[idx].unsqueeze(-1))[..., 0]
                if epoch == 0 and k == 0:
                    stats["first_minibatch_max_logp_diff"] = float((logp.detach() - old_logp[idx]).abs().max())
                ratio = torch.exp(logp - old_logp[idx])
                a = advs[idx]
                surr = torch.min(ratio * a, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * a)
                ent = entropy_of(logp_all, p).mean()
                policy_loss = -surr.mean() - cfg.entropy_coef * ent
                self.actor_opt.zero_grad()
                policy_loss.backward()
                nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.max_grad_norm)
                self.actor_opt.step()

                value_loss = self._value_loss(self.critic, self.value_norm, h_c[idx], state[idx], starts[idx],
                                              old_v[idx], rets[idx])
                self.critic_opt.zero_grad()
                (cfg.value_coef * value_loss).backward()
                nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.max_grad_norm)
                self.critic_opt.step()
                if self.uses_cost:
                    cost_loss = self._value_loss(self.cost_critic, self.cost_norm, h_k[idx], state[idx], starts[idx],
                                                 old_cv[idx], rets_c[idx])
                    self.cost_opt.zero_grad()
                    (cfg.value_coef * cost_loss).backward()
                    nn.utils.clip_grad_norm_(self.cost_critic.parameters(), cfg.max_grad_norm)
                    self.cost_opt.step()
                    stats["cost_value_loss"] += float(cost_loss.detach())
                with torch.no_grad():
                    stats["policy_loss"] += float(policy_loss)
                    stats["value_loss"] += float(value_loss)
                    stats["entropy"] += float(ent)
                    stats["approx_kl"] += float((old_logp[idx] - logp).mean())
                    stats["clip_frac"] += float(((ratio - 1).abs() > cfg.clip).float().mean())
                n_steps += 1
        for k in ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_frac", "cost_value_loss"):
            if k in stats:
                stats[k] /= n_steps
        return stats

    # --- checkpointing -------------------------------------------------------------------------
    def state_dict(self) -> dict:
        sd = {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
              "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
              "value_norm": self.value_norm.state_dict(), "gen": self.gen.get_state(),
              "torch_rng": torch.get_rng_state(), "h_actor": self.h_actor, "h_critic": self.h_critic,
              "starts": self._starts.copy()}
        if self.uses_cost:
            sd.update(cost_critic=self.cost_critic.state_dict(), cost_opt=self.cost_opt.state_dict(),
                      cost_norm=self.cost_norm.state_dict(), h_cost=self.h_cost)
        return sd

    def load_state_dict(self, sd: dict) -> None:
        self.actor.load_state_dict(sd["actor"])
        self.critic.load_state_dict(sd["critic"])
        self.actor_opt.load_state_dict(sd["actor_opt"])
        self.critic_opt.load_state_dict(sd["critic_opt"])
        self.value_norm.load_state_dict(sd["value_norm"])
        self.gen.set_state(sd["gen"])
        torch.set_rng_state(sd["torch_rng"])
        self.h_actor, self.h_critic = sd["h_actor"], sd["h_critic"]
        self._starts = np.array(sd["starts"], dtype=bool)
        if self.uses_cost:
            self.cost_critic.load_state_dict(sd["cost_critic"])
            self.cost_opt.load_state_dict(sd["cost_opt"])
            self.cost_norm.load_state_dict(sd["cost_norm"])
            self.h_cost = sd["h_cost"]


class RecurrentPolicy(Policy):
    """Greedy (argmax) acting with MAPPO's actor and a hidden state of its own [E * N, H]."""

    def __init__(self, algo: MAPPO, num_envs: int):
        self.algo, self.b = algo, num_envs * algo.num_agents
        self.reset()

    def reset(self) -> None:
        self.h = torch.zeros(self.b, self.algo.cfg.hidden, device=self.algo.device)
        self._fresh = True

    @torch.no_grad()
    def __call__(self, result) -> np.ndarray:
        algo = self.algo
        e, n = result.obs.shape[:2]
        if self._fresh:
            starts = torch.ones(self.b, device=algo.device)
        else:  # a result without "done" (a reset's, or current()) continues every episode
            starts = algo._stream_starts(result.info.get("done", np.zeros(e, dtype=bool)))
        self._fresh = False
        obs, _ = algo.view(result.obs, result.state)
        logits, self.h = algo.actor.step(obs, self.h * (1.0 - starts).unsqueeze(-1))
        logp_all, _ = masked_categorical(logits, algo.policy_mask(result.action_mask))
        return torch.argmax(logp_all, dim=-1).cpu().numpy().reshape(e, n)
