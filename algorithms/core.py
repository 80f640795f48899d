"""Recurrent MAPPO: networks, ValueNorm, rollout buffer, GAE, the PPO update (docs/reference.md, section 4).

Shapes: ``T`` rollout steps, ``E`` environments, ``N`` agents, ``B = E * N`` agent streams
(parameter sharing: every agent is one stream of the same actor and critic), ``H`` hidden size,
``L`` training chunk length, ``C = B * T / L`` chunks.

Variants override small hooks rather than copying this file:

- ``traits.uses_cost`` (the config's ``traits()``): also train a cost critic and keep cost advantages;
- ``normalize_advantage(adv_r)``: the raw GAE reward advantage -> what the policy sees
  (default: standardised over the batch);
- ``policy_advantage(adv_r, adv_c)``: what the policy loss maximises;
- ``entropy_coef_now()``: the entropy coefficient of this update (default: the config's; a
  schedule reads ``updates_done`` and the run's ``budget_updates``);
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

from fleetbench.common.hardware import resolve_precision

from .base import Algorithm, Policy
from .config import MAPPOConfig

__all__ = ["MAPPO", "RecurrentPolicy", "RecurrentNet", "ValueNorm", "RolloutBuffer", "compute_gae", "masked_categorical"]


# --- networks -----------------------------------------------------------------------------------

def _ortho(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def _gru_scan(gi, h, keep, w_hh, b_hh, save: bool):
    """The GRU recurrence, time-major: gi [L, C, 3H] input projections (with b_ih), h [C, H], keep
    [L, C, 1] (0 resets the state before step t), w_hh [3H, H], b_hh [3H] -> ys [L, C, H], and with
    ``save`` the gates the backward pass needs: ru [L, C, 2H] (r and u), n [L, C, H] and
    gh [L, C, 3H] (W_hh h + b_hh). Gate order and equations are ``nn.GRU``'s. Every step writes
    into preallocated [L, ...] buffers (``out=``): no per-step copies, no stacking afterwards."""
    l, c, h3 = gi.shape
    hd = h3 // 3
    ys = gi.new_empty(l, c, hd)
    ru = gi.new_empty(l, c, 2 * hd) if save else gi.new_empty(c, 2 * hd)
    n = gi.new_empty(l, c, hd) if save else gi.new_empty(c, hd)
    gh = gi.new_empty(l, c, h3) if save else gi.new_empty(c, h3)
    for t in range(l):
        ru_t, n_t, gh_t = (ru[t], n[t], gh[t]) if save else (ru, n, gh)
        h = h * keep[t]
        torch.addmm(b_hh, h, w_hh.t(), out=gh_t)
        torch.sigmoid(torch.add(gi[t, :, :2 * hd], gh_t[:, :2 * hd]), out=ru_t)
        torch.tanh(torch.addcmul(gi[t, :, 2 * hd:], ru_t[:, :hd], gh_t[:, 2 * hd:]), out=n_t)
        h = torch.lerp(n_t, h, ru_t[:, hd:], out=ys[t])  # (1 - u) * n + u * h
    return (ys, ru, n, gh) if save else ys


class _GRUScan(torch.autograd.Function):
    """:func:`_gru_scan` with a hand-written backward pass through time. Every factor that does not
    depend on the incoming gradient is formed for all steps at once ([L, C, H] kernels); the loop
    over steps keeps one matmul (dh_prev = dgh @ W_hh) and a few elementwise kernels written in
    place, and the weight gradient is ONE matmul over all steps, where autograd ran two matmuls
    and about twenty small kernels per step (docs/performance.md)."""

    @staticmethod
    def forward(ctx, gi, h0, keep, w_hh, b_hh):
        ys, ru, n, gh = _gru_scan(gi, h0, keep, w_hh, b_hh, save=True)
        ctx.save_for_backward(h0, keep, w_hh, ys, ru, n, gh)
        return ys

    @staticmethod
    def backward(ctx, dys):
        h0, keep, w_hh, ys, ru, n, gh = ctx.saved_tensors
        hd = h0.shape[-1]
        hp = torch.cat([h0[None], ys[:-1]], 0) * keep  # the state entering each step, after its reset
        r, u, h_n = ru[..., :hd], ru[..., hd:], gh[..., 2 * hd:]
        a_n = (1 - u) * (1 - n * n)  # dL/d(n's pre-activation) = dh * a_n
        a_u = (hp - n) * u * (1 - u)  # dL/d(u's pre-activation) = dh * a_u
        a_r = h_n * r * (1 - r)  # dL/d(r's pre-activation) = d_n * a_r
        dgi = torch.empty_like(gh)  # [L, C, 3H]
        dgh = torch.empty_like(gh)
        dh = torch.zeros_like(h0)
        for t in reversed(range(ys.shape[0])):
            dh = dh + dys[t]
            d_n = torch.mul(dh, a_n[t], out=dgi[t, :, 2 * hd:])
            torch.mul(d_n, a_r[t], out=dgh[t, :, :hd])
            torch.mul(dh, a_u[t], out=dgh[t, :, hd:2 * hd])
            torch.mul(d_n, r[t], out=dgh[t, :, 2 * hd:])
            dh = torch.addmm(dh * u[t], dgh[t], w_hh) * keep[t]  # into the state before the reset
        dgi[..., :2 * hd] = dgh[..., :2 * hd]
        flat = dgh.reshape(-1, 3 * hd)
        d_w = flat.t() @ hp.reshape(-1, hd)  # every step's weight gradient in one matmul
        return dgi, dh, None, d_w, flat.sum(0)


class RecurrentNet(nn.Module):
    """Input -> Dense(H) -> ReLU -> GRU(H) -> Dense(H) -> ReLU -> Dense(out) (paper 5.1).

    The GRU's parameters live in an ``nn.GRU`` (its names, initialisation and checkpoints), but
    the recurrence is written out here, for two reasons measured in docs/performance.md:

    - an episode start inside a training chunk is a masked reset of the hidden state inside one
      pass (``h * keep[t]``), not a split of the chunk into several fused calls;
    - the input projections of all steps are one matmul, and the recurrence has a hand-written
      backward pass (:class:`_GRUScan`) with one weight-gradient matmul over all steps.

    ``step`` and ``sequence`` run the same code, so in float32 the update's first minibatch
    reproduces the rollout's log-probabilities bit for bit. With ``bf16`` the whole pass runs in
    bfloat16 (float32 master weights cast once per call, not per step, as autocast did per op);
    outputs and the carried hidden state come back float32.
    """

    def __init__(self, in_dim: int, hidden: int, out_dim: int, out_gain: float, bf16: bool = False):
        super().__init__()
        self.hidden = hidden
        self.bf16 = bf16
        self.inp = _ortho(nn.Linear(in_dim, hidden), math.sqrt(2))
        self.gru = nn.GRU(hidden, hidden, batch_first=True)
        for name, p in self.gru.named_parameters():
            if name.startswith("weight"):
                nn.init.orthogonal_(p)
            else:
                nn.init.zeros_(p)
        self.mid = _ortho(nn.Linear(hidden, hidden), math.sqrt(2))
        self.out = _ortho(nn.Linear(hidden, out_dim), out_gain)

    def _forward(self, x: torch.Tensor, h: torch.Tensor, keep: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """x [C, L, D], h [C, H], keep [C, L] (0 where the hidden state resets before step t) or
        None -> (out [C, L, out], h after the last step), both float32. Runs time-major inside."""
        dt = torch.bfloat16 if self.bf16 else x.dtype
        lin = nn.functional.linear
        w = {k: v.to(dt) for k, v in self.named_parameters()}  # one cast per call (a no-op in float32)
        x, h = x.transpose(0, 1).to(dt), h.to(dt)  # [L, C, D]
        z = torch.relu(lin(x, w["inp.weight"], w["inp.bias"]))
        gi = lin(z, w["gru.weight_ih_l0"], w["gru.bias_ih_l0"])  # [L, C, 3H]: every step's input projection at once
        w_hh, b_hh = w["gru.weight_hh_l0"], w["gru.bias_hh_l0"]
        keep = torch.ones(x.shape[:2], dtype=dt, device=x.device) if keep is None else keep.t().to(dt)
        keep = keep[..., None]  # [L, C, 1]
        if torch.is_grad_enabled():
            y = _GRUScan.apply(gi, h, keep, w_hh, b_hh)
        else:
            y = _gru_scan(gi, h, keep, w_hh, b_hh, False)
        out = lin(torch.relu(lin(y, w["mid.weight"], w["mid.bias"])), w["out.weight"], w["out.bias"])
        return out.transpose(0, 1).float(), y[-1].float()

    def step(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step: x [B, D], h [B, H] (already reset where an episode starts) -> (out [B, out], h')."""
        out, h = self._forward(x[:, None], h, None)
        return out[:, 0], h

    def sequence(self, x: torch.Tensor, h0: torch.Tensor, starts: torch.Tensor) -> torch.Tensor:
        """x [C, L, D], h0 [C, H], starts [C, L] (1 where an episode starts) -> out [C, L, out]."""
        return self._forward(x, h0, 1.0 - starts)[0]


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
    values: torch.Tensor  # de-normalised (GAE)
    values_n: torch.Tensor  # the critic's own (normalised) output: the value-clipping anchor
    rewards: torch.Tensor
    terminated: torch.Tensor  # [T, B] 1.0 where the episode terminated after step t
    truncated: torch.Tensor
    boot: torch.Tensor  # the terminal value where terminated (0 where truncated: the horizon ends the stream)
    costs: torch.Tensor
    cost_values: torch.Tensor
    cost_values_n: torch.Tensor
    cost_boot: torch.Tensor
    h_cost: torch.Tensor
    t: int = 0

    @classmethod
    def allocate(cls, t: int, b: int, obs_dim: int, state_dim: int, actions: int, hidden: int, device) -> "RolloutBuffer":
        z = lambda *s, dtype=torch.float32: torch.zeros(*s, dtype=dtype, device=device)  # noqa: E731
        return cls(z(t, b, obs_dim), z(t, b, state_dim), z(t, b, actions, dtype=torch.bool), z(t, b),
                   z(t, b, hidden), z(t, b, hidden), z(t, b, dtype=torch.long), z(t, b), z(t, b), z(t, b), z(t, b),
                   z(t, b), z(t, b), z(t, b), z(t, b), z(t, b), z(t, b), z(t, b), z(t, b, hidden))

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

class MAPPO(Algorithm):
    """Recurrent MAPPO with a shared GRU actor and a centralised GRU critic.

    The trainer's view is :class:`algorithms.base.Algorithm`; inside, ``act`` samples for all
    B = E * N agent streams and remembers what the update needs, ``observe`` stores the transition
    with its bootstrap value (0 on truncation, :meth:`terminal_value` on termination)
    and tracks episode starts for the hidden-state resets, and ``update`` runs GAE and PPO.

    Value semantics (one rule for every reward term, docs/algorithms.md): the horizon is a time
    limit that the critic sees (``time_left`` in the state), so the return is a finite sum to the
    horizon. A truncated episode bootstraps 0 (its stream ends there), and a success-terminated
    one the discounted sum, to the horizon, of what its absorbing state pays per step
    (``info["absorbing_terms"]``, weighted by this method's own weights). So finishing is worth
    exactly what staying finished would earn, never less than not finishing.
    """

    def __init__(self, cfg: MAPPOConfig, spec, num_envs: int, device: str = "cpu", seed: int = 0):
        super().__init__(cfg, spec, num_envs, device, seed)
        self.device = torch.device(device)
        self._obs_cols = spec.columns("obs", () if cfg.energy_obs else spec.energy_fields)
        self._state_cols = spec.columns("state", () if cfg.critic_energy_obs else spec.energy_fields)
        o, c = self.inputs(np.zeros((1, 1, spec.obs_dim), np.float32), np.zeros((1, 1, spec.state_dim), np.float32))
        self.obs_dim, self.state_dim = o.shape[-1], c.shape[-1]
        torch.manual_seed(seed)
        self.gen = torch.Generator(device="cpu").manual_seed(seed)
        h = cfg.hidden
        # "auto" is normally resolved (and recorded) by the trainer; an algorithm built directly resolves it here
        bf16 = resolve_precision(cfg.precision, str(self.device)) == "bf16"
        self.actor = RecurrentNet(self.obs_dim, h, self.num_actions, 0.01, bf16).to(self.device)
        self.critic = RecurrentNet(self.state_dim, h, 1, 1.0, bf16).to(self.device)
        self.actor_opt = self._adam(self.actor, cfg.lr)
        self.critic_opt = self._adam(self.critic, cfg.critic_lr)
        self.value_norm = (ValueNorm() if cfg.use_valuenorm else _Identity()).to(self.device)
        if self.uses_cost:
            self.cost_critic = RecurrentNet(self.state_dim, h, 1, 1.0, bf16).to(self.device)
            self.cost_opt = self._adam(self.cost_critic, cfg.critic_lr)
            self.cost_norm = (ValueNorm() if cfg.use_valuenorm else _Identity()).to(self.device)
        self.h_actor = self.h_critic = self.h_cost = None
        self._starts = np.ones(num_envs, dtype=bool)  # [E] the next observation starts an episode
        self._buf: RolloutBuffer | None = None
        self._step: dict | None = None  # what act() saw and chose, for observe()
        self.updates_done = 0

    def _adam(self, net: nn.Module, lr: float) -> torch.optim.Adam:
        """Adam with the fused kernel (one pass over all parameters: 2.7x faster per step than the
        per-parameter loop on the 2-core CPU, docs/performance.md)."""
        return torch.optim.Adam(net.parameters(), lr=lr, eps=self.cfg.adam_eps, fused=True)

    # --- what the method sees and optimises ---------------------------------------------------
    def reward(self, terms: dict[str, np.ndarray]) -> np.ndarray:
        """Weighted sum of the scenario's reward terms [E, N] (weights from the config), float64."""
        total = 0.0
        for name, w in self.cfg.weights().items():
            if w and name in terms:
                total = total + w * terms[name]
        return np.asarray(total, dtype=np.float64)

    def objective(self, terms: dict[str, np.ndarray], cost: np.ndarray) -> np.ndarray:
        """What this method maximises per step, in reward units: its reward, less its cost at the
        current price (``cost_price``; the reward audit, bench/audit.py, discounts the two parts by
        ``gamma`` and ``cost_discount()``)."""
        return self.reward(terms) - self.cost_price() * np.asarray(cost, dtype=np.float64)

    def view(self, obs: np.ndarray, state: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Actor input and critic input [B, D] from the simulator's [E, N, D] arrays.

        Without ``energy_obs`` (``critic_energy_obs``) the spec's energy fields (navigation: own
        battery, the fleet's batteries) are dropped by name from the actor's (critic's) input.
        """
        obs, state = self.inputs(obs, state)
        b = obs.shape[0] * obs.shape[1]
        return (torch.from_numpy(np.ascontiguousarray(obs.reshape(b, -1), dtype=np.float32)).to(self.device),
                torch.from_numpy(np.ascontiguousarray(state.reshape(b, -1), dtype=np.float32)).to(self.device))

    def inputs(self, obs: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The actor's and the critic's inputs [E, N, D] from the scenario's obs and state (a hook:
        IPPO, for example, gives its critic the observation instead of the global state)."""
        return (obs if self.cfg.energy_obs else obs[..., self._obs_cols],
                state if self.cfg.critic_energy_obs else state[..., self._state_cols])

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
        boot = torch.zeros(b, device=self.device)  # truncation at the horizon: the stream ends (0)
        cboot = torch.zeros(b, device=self.device)  # and an absorbing state has no cost
        if result.terminated.any():
            tv = self.terminal_value(info.get("absorbing_terms"), self.spec.horizon - info["episode"]["length"])
            term = torch.from_numpy(np.repeat(result.terminated, n)).to(self.device)
            boot = torch.where(term, torch.from_numpy(tv.reshape(b)).to(self.device), boot)
        self._buf.add(obs=st["obs"], state=st["state"], mask=torch.from_numpy(st["mask"].reshape(b, -1)).to(self.device),
                      starts=st["starts"], h_actor=out["h_actor"], h_critic=out["h_critic"], actions=out["actions"],
                      logp=out["logp"], values=out["values"], values_n=out["values_n"], rewards=torch.from_numpy(rew.reshape(b)).to(self.device),
                      terminated=torch.from_numpy(np.repeat(result.terminated, n).astype(np.float32)).to(self.device),
                      truncated=torch.from_numpy(np.repeat(result.truncated, n).astype(np.float32)).to(self.device),
                      boot=boot, costs=torch.from_numpy(result.cost.reshape(b).astype(np.float32)).to(self.device),
                      cost_values=out.get("cost_values", torch.zeros(b)),
                      cost_values_n=out.get("cost_values_n", torch.zeros(b)), cost_boot=cboot,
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
        stats = self.ppo_update(buf, last_v, last_c)
        self.updates_done += 1
        return stats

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
            out["values_n"] = v[:, 0]
            out["values"] = self.value_norm.denormalize(v[:, 0])
            if self.uses_cost:
                self.h_cost = self.h_cost * keep
                out["h_cost"] = self.h_cost
                c, self.h_cost = self.cost_critic.step(state, self.h_cost)
                out["cost_values_n"] = c[:, 0]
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
    def terminal_value(self, absorbing: dict[str, np.ndarray] | None, steps_left: np.ndarray) -> np.ndarray:
        """Value of a success-terminated episode's final state [E, N] (``steps_left [E]`` to the horizon).

        ``absorbing``: the scenario's per-step terms of the terminated state (``info["absorbing_terms"]``,
        each [E, N]) or None (a scenario whose terminated state pays nothing). The value is this
        method's reward of those terms, paid every step to the horizon: r * (1 - gamma^k) / (1 - gamma).
        """
        if not absorbing:
            return np.zeros((len(steps_left), self.num_agents), dtype=np.float32)
        r = self.reward(absorbing)
        g = self.cfg.gamma
        k = np.asarray(steps_left, dtype=np.float64)[:, None]
        factor = k if g == 1.0 else (1.0 - g**k) / (1.0 - g)
        return np.broadcast_to(r * factor, (len(steps_left), self.num_agents)).astype(np.float32)

    def policy_advantage(self, adv_r: torch.Tensor, adv_c: torch.Tensor | None) -> torch.Tensor:
        return adv_r

    def normalize_advantage(self, adv_r: torch.Tensor) -> torch.Tensor:
        """The raw GAE reward advantages [T, B] -> what ``policy_advantage`` receives: standardised
        over the whole batch (MAPPO's choice). Override for another normalisation, or none."""
        return (adv_r - adv_r.mean()) / (adv_r.std() + 1e-8)

    def entropy_coef_now(self) -> float:
        """The entropy bonus's coefficient for this update; ``updates_done`` updates are behind it
        and ``budget_updates`` (None outside the trainer) make up the run."""
        return self.cfg.entropy_coef

    def cost_advantage(self, adv_c: torch.Tensor, reward_adv: torch.Tensor | None = None) -> torch.Tensor:
        """The cost advantage the policy sees (``reward_adv``: the raw reward advantages): centred, not
        scaled (OmniSafe's PPOLag). Dividing by its own standard deviation, when depletions are rare,
        blew critic noise up to unit variance."""
        return adv_c - adv_c.mean()

    def after_rollout(self, episode_costs: list[float]) -> dict:
        return {}

    def imitation_loss(self, obs: torch.Tensor, mask: torch.Tensor, starts: torch.Tensor, labels: torch.Tensor,
                       h0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Cross-entropy of the (masked) policy on a teacher's actions, and the argmax accuracy, for
        sequences ``obs [S, T, obs]``, ``mask [S, T, A]``, ``starts``/``labels [S, T]`` from ``h0 [S, H]``
        (the warm start of bench/imitation.py)."""
        logits = self.actor.sequence(obs, h0, starts)
        logp_all, _ = masked_categorical(logits, mask if self.cfg.use_mask else None)
        loss = -logp_all.gather(-1, labels.unsqueeze(-1)).mean()
        return loss, (logp_all.detach().argmax(-1) == labels).float().mean()

    # --- the update ----------------------------------------------------------------------------
    def _chunks(self, x: torch.Tensor) -> torch.Tensor:
        """[T, B, ...] -> [C, L, ...] with chunks of one stream's consecutive steps."""
        t, b, rest = x.shape[0], x.shape[1], x.shape[2:]
        l = self.cfg.chunk_length
        return x.transpose(0, 1).reshape(b * (t // l), l, *rest)

    def _value_loss(self, net, norm, h0, state, starts, old_v_n, returns) -> tuple[torch.Tensor, torch.Tensor]:
        """Clipped Huber value loss in the normalised space, anchored at the critic's own output at
        rollout time (``old_v_n``, as on-policy MAPPO stores it), not at the old value re-normalised
        with the updated statistics: that anchor sits away from the critic's output after every
        ValueNorm update, and clipping then cut the gradient of most samples in the first epochs.
        Returns the loss and the critic's outputs."""
        cfg = self.cfg
        v = net.sequence(state, h0, starts)[..., 0]
        ret_n = norm.normalize(returns)
        v_clip = old_v_n + (v - old_v_n).clamp(-cfg.value_clip, cfg.value_clip)
        loss = torch.max(_huber(v - ret_n, cfg.huber_delta), _huber(v_clip - ret_n, cfg.huber_delta)).mean()
        return loss, v

    def ppo_update(self, buf: RolloutBuffer, last_value: torch.Tensor, last_cost_value: torch.Tensor | None) -> dict:
        cfg = self.cfg
        adv_r, ret = compute_gae(buf.rewards, buf.values, buf.terminated, buf.truncated, buf.boot, last_value,
                                 cfg.gamma, cfg.gae_lambda)
        self.value_norm.update(ret)
        raw_r = adv_r
        adv_r = self.normalize_advantage(adv_r)
        adv_c = ret_c = None
        if self.uses_cost:
            adv_c, ret_c = compute_gae(buf.costs, buf.cost_values, buf.terminated, buf.truncated, buf.cost_boot,
                                       last_cost_value, self.cost_discount(), cfg.gae_lambda)
            self.cost_norm.update(ret_c)
            adv_c = self.cost_advantage(adv_c, raw_r)
        adv = self.policy_advantage(adv_r, adv_c)

        ch = self._chunks
        obs, state, mask, starts = ch(buf.obs), ch(buf.state), ch(buf.mask), ch(buf.starts)
        actions, old_logp, old_v, rets, advs = ch(buf.actions), ch(buf.logp), ch(buf.values_n), ch(ret), ch(adv)
        h_a, h_c = ch(buf.h_actor)[:, 0], ch(buf.h_critic)[:, 0]
        if self.uses_cost:
            old_cv, rets_c, h_k = ch(buf.cost_values_n), ch(ret_c), ch(buf.h_cost)[:, 0]
        n_chunks = obs.shape[0]
        per = n_chunks // cfg.num_minibatches
        ent_coef = float(self.entropy_coef_now())
        stats = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "approx_kl": 0.0, "clip_frac": 0.0,
                 "value_clip_frac": 0.0, "first_minibatch_max_logp_diff": None, "first_minibatch_max_value_diff": None}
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
                policy_loss = -surr.mean() - ent_coef * ent
                value_loss, v_new = self._value_loss(self.critic, self.value_norm, h_c[idx], state[idx], starts[idx],
                                                     old_v[idx], rets[idx])
                if epoch == 0 and k == 0:  # the anchor is the critic's output: < 1e-6 in float32
                    stats["first_minibatch_max_value_diff"] = float((v_new.detach() - old_v[idx]).abs().max())
                total = policy_loss + cfg.value_coef * value_loss  # disjoint parameters: one backward pass
                nets = [(self.actor, self.actor_opt), (self.critic, self.critic_opt)]
                if self.uses_cost:
                    cost_loss, _ = self._value_loss(self.cost_critic, self.cost_norm, h_k[idx], state[idx],
                                                    starts[idx], old_cv[idx], rets_c[idx])
                    total = total + cfg.value_coef * cost_loss
                    nets.append((self.cost_critic, self.cost_opt))
                    stats["cost_value_loss"] += float(cost_loss.detach())
                for _, opt in nets:
                    opt.zero_grad()
                total.backward()
                for net, opt in nets[1:] if self.updates_done < cfg.critic_warmup_updates else nets:
                    nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
                    opt.step()
                with torch.no_grad():
                    stats["policy_loss"] += float(policy_loss)
                    stats["value_loss"] += float(value_loss)
                    stats["entropy"] += float(ent)
                    stats["approx_kl"] += float((old_logp[idx] - logp).mean())
                    stats["clip_frac"] += float(((ratio - 1).abs() > cfg.clip).float().mean())
                    stats["value_clip_frac"] += float(((v_new - old_v[idx]).abs() > cfg.value_clip).float().mean())
                n_steps += 1
        for k in ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_frac", "value_clip_frac", "cost_value_loss"):
            if k in stats:
                stats[k] /= n_steps
        stats["entropy_coef"] = ent_coef
        return stats

    # --- checkpointing -------------------------------------------------------------------------
    def state_dict(self) -> dict:
        sd = {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
              "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
              "value_norm": self.value_norm.state_dict(), "gen": self.gen.get_state(),
              "torch_rng": torch.get_rng_state(), "h_actor": self.h_actor, "h_critic": self.h_critic,
              "starts": self._starts.copy(), "updates_done": self.updates_done}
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
        self.updates_done = int(sd.get("updates_done", 0))  # absent in checkpoints made before it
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
