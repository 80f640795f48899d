"""The reference update, shape for shape: marlbenchmark/on-policy's rMAPPO update (de66d7a) rebuilt
from its description, so that ``fleetbench bench update`` can time it beside ours in one process on
the same CPU. Written here, not copied; what it reproduces, with the file it comes from:

- the networks (``r_actor_critic.py``, ``mlp.py``, ``rnn.py``, ``act.py``): LayerNorm on the input,
  Linear(D, H) + ReLU + LayerNorm, Linear(H, H) + ReLU + LayerNorm, ``nn.GRU(H, H)`` split where an
  episode starts inside a chunk, LayerNorm, then Linear(H, A) (a Categorical over the available
  actions) or Linear(H, 1);
- the minibatch (``shared_buffer.py: recurrent_generator``): numpy arrays cut into chunks of
  ``L`` steps per index in a Python loop, stacked time-major ``[L, C, ...]`` and flattened;
- the losses and steps (``r_mappo.py: ppo_update``): the clipped surrogate with active masks, the
  clipped Huber value loss with ValueNorm updated per minibatch, then two backward passes, each
  followed by gradient clipping and a (default, per-parameter) Adam step.

Defaults are its MPE simple_spread at N = 7 (observation 42, state 7 x 42 = 294, 5 actions) with the
paper's settings (16 envs x 100 steps, hidden 256, 10 epochs x 4 minibatches, chunks of 10).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

__all__ = ["PeerUpdate", "matmul_macs"]


def _mlp_base(d: int, h: int) -> nn.Module:
    return nn.Sequential(nn.LayerNorm(d), nn.Linear(d, h), nn.ReLU(), nn.LayerNorm(h),
                         nn.Linear(h, h), nn.ReLU(), nn.LayerNorm(h))


class _Net(nn.Module):
    """Base -> GRU (split at episode starts) -> LayerNorm -> head: on-policy's R_Actor / R_Critic."""

    def __init__(self, d: int, h: int, out: int):
        super().__init__()
        self.base, self.rnn, self.norm, self.head = _mlp_base(d, h), nn.GRU(h, h), nn.LayerNorm(h), nn.Linear(h, out)
        for name, p in self.rnn.named_parameters():
            nn.init.orthogonal_(p) if "weight" in name else nn.init.zeros_(p)

    def forward(self, x: torch.Tensor, h0: torch.Tensor, masks: torch.Tensor, length: int) -> torch.Tensor:
        """x [L * C, D] time-major, h0 [C, H], masks [L * C, 1] (0 where an episode starts) -> [L * C, out]."""
        c = h0.shape[0]
        x = self.base(x).view(length, c, -1)
        m = masks.view(length, c)
        cuts = [0] + ((m[1:] == 0).any(dim=-1).nonzero().flatten() + 1).tolist() + [length]
        hxs, outs = h0[None], []
        for a, b in zip(cuts[:-1], cuts[1:]):
            y, hxs = self.rnn(x[a:b], (hxs * m[a].view(1, -1, 1)).contiguous())
            outs.append(y)
        return self.head(self.norm(torch.cat(outs, 0).reshape(length * c, -1)))


class _ValueNorm:
    def __init__(self, beta: float = 0.99999, eps: float = 1e-5):
        self.beta, self.eps = beta, eps
        self.mean, self.mean_sq, self.debias = torch.zeros(1), torch.zeros(1), torch.zeros(1)

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        self.mean.mul_(self.beta).add_(x.mean() * (1 - self.beta))
        self.mean_sq.mul_(self.beta).add_((x ** 2).mean() * (1 - self.beta))
        self.debias.mul_(self.beta).add_(1 - self.beta)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        mean = self.mean / self.debias.clamp(min=self.eps)
        var = (self.mean_sq / self.debias.clamp(min=self.eps) - mean ** 2).clamp(min=1e-2)
        return (x - mean) / var.sqrt()


def _huber(e: torch.Tensor, d: float) -> torch.Tensor:
    a = (abs(e) <= d).float()
    return a * e ** 2 / 2 + (1 - a) * d * (abs(e) - d / 2)


class PeerUpdate:
    """One rMAPPO update on a synthetic rollout of the given shapes; ``run()`` times nothing itself."""

    def __init__(self, obs_dim: int = 42, state_dim: int = 294, actions: int = 5, agents: int = 7, envs: int = 16,
                 steps: int = 100, hidden: int = 256, epochs: int = 10, minibatches: int = 4, chunk: int = 10,
                 seed: int = 0):
        g = np.random.default_rng(seed)
        torch.manual_seed(seed)
        self.epochs, self.minibatches, self.chunk = epochs, minibatches, chunk
        self.actor, self.critic = _Net(obs_dim, hidden, actions), _Net(state_dim, hidden, 1)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=7e-4, eps=1e-5)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=7e-4, eps=1e-5)
        self.value_norm = _ValueNorm()
        t, e, n = steps, envs, agents
        f32 = lambda *s: g.standard_normal(s).astype(np.float32)  # noqa: E731
        # the buffer's arrays [T, E, N, ...], as the rollout leaves them; episodes fill a rollout
        self.buf = {"share_obs": f32(t, e, n, state_dim), "obs": f32(t, e, n, obs_dim),
                    "actions": g.integers(0, actions, (t, e, n, 1)).astype(np.float32),
                    "logp": -np.abs(f32(t, e, n, 1)), "values": f32(t, e, n, 1), "returns": f32(t, e, n, 1),
                    "masks": np.ones((t, e, n, 1), np.float32), "active": np.ones((t, e, n, 1), np.float32),
                    "adv": f32(t, e, n, 1), "avail": np.ones((t, e, n, actions), np.float32)}
        self.buf["masks"][0] = 0.0
        self.h_actor, self.h_critic = f32(t, e, n, hidden) * 0.1, f32(t, e, n, hidden) * 0.1

    def _minibatches(self):
        """on-policy's recurrent generator: [T, E, N, D] -> per stream in time order, then chunk by chunk."""
        cast = lambda x: x.transpose(1, 2, 0, 3).reshape(-1, *x.shape[3:])  # noqa: E731
        data = {k: cast(v) for k, v in self.buf.items()}
        h_a, h_c = cast(self.h_actor), cast(self.h_critic)
        chunks = len(h_a) // self.chunk
        per = chunks // self.minibatches
        rand = torch.randperm(chunks).numpy()
        for m in range(self.minibatches):
            idx = rand[m * per:(m + 1) * per]
            parts = {k: [] for k in data}
            ha, hc = [], []
            for i in idx:
                s = i * self.chunk
                for k, v in data.items():
                    parts[k].append(v[s:s + self.chunk])
                ha.append(h_a[s])
                hc.append(h_c[s])
            out = {k: torch.from_numpy(np.stack(v, axis=1).reshape(self.chunk * per, -1)) for k, v in parts.items()}
            out["h_actor"], out["h_critic"] = torch.from_numpy(np.stack(ha)), torch.from_numpy(np.stack(hc))
            yield out

    def run(self) -> None:
        for _ in range(self.epochs):
            for b in self._minibatches():
                logits = self.actor(b["obs"], b["h_actor"], b["masks"], self.chunk)
                logits = logits.masked_fill(b["avail"] == 0, -1e10)
                dist = torch.distributions.Categorical(logits=logits)
                logp = dist.log_prob(b["actions"].squeeze(-1).long()).unsqueeze(-1)
                entropy = dist.entropy().mean()
                ratio = torch.exp(logp - b["logp"])
                surr = torch.min(ratio * b["adv"], ratio.clamp(0.8, 1.2) * b["adv"])
                policy_loss = (-surr.sum(-1, keepdim=True) * b["active"]).sum() / b["active"].sum()
                values = self.critic(b["share_obs"], b["h_critic"], b["masks"], self.chunk)
                self.actor_opt.zero_grad()
                (policy_loss - 0.01 * entropy).backward()
                nn.utils.clip_grad_norm_(self.actor.parameters(), 10.0)
                self.actor_opt.step()
                clipped = b["values"] + (values - b["values"]).clamp(-0.2, 0.2)
                self.value_norm.update(b["returns"])
                ret = self.value_norm.normalize(b["returns"])
                loss = torch.max(_huber(ret - values, 10.0), _huber(ret - clipped, 10.0))
                value_loss = (loss * b["active"]).sum() / b["active"].sum()
                self.critic_opt.zero_grad()
                value_loss.backward()
                nn.utils.clip_grad_norm_(self.critic.parameters(), 10.0)
                self.critic_opt.step()
                value_loss.item(), policy_loss.item(), entropy.item()  # on-policy reads each minibatch's losses


def matmul_macs(dims: list[tuple[int, int]], hidden: int) -> int:
    """Multiply-accumulates of one sample's forward pass through recurrent nets ``dims`` = [(in, out)]:
    the input layer, one more H x H layer (before the GRU in on-policy's, after it in ours), the
    GRU's input and recurrent projections (3H each) and the head. Both updates run a sample through
    this forward and its backward (about 2 more) once per epoch."""
    h = hidden
    return sum(d * h + 7 * h * h + h * o for d, o in dims)
