"""TorchRL's own MAPPO (shared MLP actor with the action mask, centralised MLP critic, GAE, clipped
PPO loss) training on fleetbench's batched simulator through ``scenarios.torchrl_env``.

    python examples/torchrl_mappo.py --iterations 5     # navigation-n4, 16 envs, a few iterations

It follows TorchRL's multi-agent PPO tutorial; nothing of fleetbench's trainer is used, which is
the point: any TorchRL / BenchMARL-style algorithm can train on our scenarios this way.
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.modules import MaskedCategorical, MultiAgentMLP, ProbabilisticActor
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from fleetbench.scenarios.torchrl_env import FleetTorchRLEnv


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="navigation-n4", help="registered scenario")
    ap.add_argument("--envs", type=int, default=16, help="batched environments")
    ap.add_argument("--iterations", type=int, default=5, help="collect + update iterations")
    ap.add_argument("--seed", type=int, default=0, help="random seed")
    args = ap.parse_args(argv)
    torch.manual_seed(args.seed)
    env = FleetTorchRLEnv(args.scenario, num_envs=args.envs, seed=args.seed, mask="paper")
    n, a = env.env.num_agents, env.env.spec.num_actions
    obs_dim = env.observation_spec["robot", "observation"].shape[-1]
    state_dim = env.observation_spec["state"].shape[-1]
    frames = args.envs * env.env.config.horizon

    actor_net = MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=a, n_agents=n, centralised=False,
                              share_params=True, depth=2, num_cells=128, activation_class=nn.Tanh)
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[("robot", "observation")], out_keys=[("robot", "logits")]),
        in_keys={"logits": ("robot", "logits"), "mask": ("robot", "action_mask")}, out_keys=[("robot", "action")],
        distribution_class=MaskedCategorical, return_log_prob=True, log_prob_key=("robot", "sample_log_prob"))
    # the critic sees each robot's agent-specific state (the global information CTDE allows)
    critic = TensorDictModule(MultiAgentMLP(n_agent_inputs=state_dim, n_agent_outputs=1, n_agents=n, centralised=False,
                                            share_params=True, depth=2, num_cells=128, activation_class=nn.Tanh),
                              in_keys=["state"], out_keys=[("robot", "state_value")])
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic, clip_epsilon=0.2, entropy_coeff=0.01,
                       normalize_advantage=True)
    loss.set_keys(reward=("robot", "reward"), action=("robot", "action"), sample_log_prob=("robot", "sample_log_prob"),
                  value=("robot", "state_value"), done=("robot", "done"), terminated=("robot", "terminated"))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-4)
    collector = Collector(env, actor, frames_per_batch=frames, total_frames=frames * args.iterations)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames), sampler=SamplerWithoutReplacement(), batch_size=frames // 4)
    history = []
    t0 = time.perf_counter()
    for it, batch in enumerate(collector):
        # per-agent done flags for GAE come from the environment itself
        with torch.no_grad():
            loss.value_estimator(batch, params=loss.critic_network_params, target_params=loss.target_critic_network_params)
        buffer.extend(batch.reshape(-1))
        for _ in range(4):
            for _ in range(4):
                mb = buffer.sample()
                parts = loss(mb)
                total = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
                opt.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
                opt.step()
        collector.update_policy_weights_()
        rew = batch["next", "robot", "reward"].mean().item()
        last = float(total.detach())
        history.append({"iteration": it, "frames": (it + 1) * frames, "mean_reward": rew,
                        "loss": last, "episodes_done": int(batch["next", "done"].sum())})
        print(f"iteration {it}: mean task reward {rew:.4f}, loss {last:.4f}, "
              f"{(it + 1) * frames / (time.perf_counter() - t0):.0f} env-steps/s")
    collector.shutdown()
    return {"history": history}


if __name__ == "__main__":
    main()
