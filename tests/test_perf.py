"""The benchmarks measure what training does (issue 46): `bench train`'s rates are a real
`fleetbench train` run's own, and `bench update` times our update beside the reference's shapes."""

from __future__ import annotations

import json

from fleetbench.bench.identity import resolve
from fleetbench.bench.perf import bench_train, run_rates
from fleetbench.common.rundir import RunDir

TINY = {"num_envs": "2", "rollout_steps": "20", "chunk_length": "10", "hidden": "16", "ppo_epochs": "1",
        "num_minibatches": "2", "train.eval_envs": "2"}


def test_bench_train_reports_the_rate_its_run_logs_and_names_the_cpu(tmp_path):
    lines = []
    rows = bench_train("mappo", "navigation-n4", updates=4, threads=1, precisions=("fp32",), eval_period=2,
                       keep=str(tmp_path), extra=TINY, echo=lines.append)
    row = rows[0]
    run = RunDir(row["run"])
    log = run.read_log()
    ups = [r for r in log if r["kind"] == "update"]
    assert len(ups) == 4 and [r["update"] for r in log if r["kind"] == "eval"] == [2, 4]
    per = 2 * 20
    logged = len(ups) * per / sum(per / r["steps_per_s"] for r in ups)  # the rate the run's rows say
    assert abs(row["training_alone"] / logged - 1) < 0.03
    assert row["env_steps_per_s"] <= row["without_evaluation"] <= row["training_alone"] * 1.0001
    assert abs(sum(row["shares"].values()) - 1) < 1e-6
    # it timed that config, as `fleetbench train` makes it, and says on what
    meta = json.loads((run.path / "config.json").read_text())
    spec = resolve("mappo", "navigation-n4", 0, {**TINY, "precision": "fp32", "train.eval_every": "0.5",
                                                 "train.checkpoint_every": "2", "train.eval_min_steps": "0"})
    assert spec.same_run(meta)
    assert lines[0].startswith("CPU: ") and "family" in lines[0] and "AVX-512" in lines[0]
    assert any("fp32" in line for line in lines)
    assert run_rates(log)["training_alone"] == row["training_alone"]


def test_the_reference_update_splits_its_gru_at_episode_starts_and_trains():
    """bench/peer.py's rMAPPO-shaped update: its recurrent pass cut at episode starts equals the GRU
    stepped one step at a time with the state reset there, and an update moves both networks."""
    import torch

    from fleetbench.bench.peer import PeerUpdate, _Net, matmul_macs

    torch.manual_seed(0)
    net = _Net(5, 8, 3)
    length, c = 6, 4
    x, h0 = torch.randn(length * c, 5), torch.randn(c, 8)
    masks = torch.ones(length, c)
    masks[2, 1] = masks[4, 3] = 0.0
    out = net(x, h0, masks.reshape(-1, 1), length)
    with torch.no_grad():
        z, h, ref = net.base(x).view(length, c, -1), h0[None], []
        for t in range(length):
            y, h = net.rnn(z[t:t + 1], h * masks[t].view(1, -1, 1))
            ref.append(y[0])
        ref = net.head(net.norm(torch.cat(ref)))
    assert (out - ref).abs().max() < 1e-5
    peer = PeerUpdate(5, 7, 3, agents=2, envs=2, steps=20, hidden=8, epochs=1, minibatches=2, chunk=10)
    before = [p.detach().clone() for p in list(peer.actor.parameters()) + list(peer.critic.parameters())]
    peer.run()
    after = list(peer.actor.parameters()) + list(peer.critic.parameters())
    assert all(not torch.equal(a, b) for a, b in zip(after, before) if a.grad is not None)
    assert matmul_macs([(42, 5), (294, 1)], 256) == 42 * 256 + 7 * 256 * 256 + 256 * 5 + 294 * 256 + 7 * 256 * 256 + 256


def test_bench_update_times_ours_beside_the_reference_at_the_same_sizes():
    from fleetbench.bench.perf import bench_update

    lines = []
    res = bench_update("mappo", "navigation-n4", rounds=2, threads=1, extra=TINY, profile=True, echo=lines.append)
    names = list(res["seconds"])
    assert names[0] == "fleetbench mappo" and names[1].startswith("on-policy shapes (MPE, obs 42, state 294)")
    assert names[2].startswith("on-policy at our shapes") and len(names) == 3
    assert all(len(v) == 2 and min(v) > 0 for v in res["seconds"].values())
    assert len(res["ratio_per_round"]) == 2 and 0 < res["matmul_work_ratio"] < 1
    assert lines[0].startswith("CPU: ") and "fp32" in lines[0]
    for b in res["breakdown"].values():  # the categories account for the profiled wall time
        assert abs(sum(v for k, v in b.items() if k != "wall (profiled)") - b["wall (profiled)"]) < 1e-6 or \
            b["Python and dispatch"] == 0.0


def test_bench_train_never_times_an_old_run_again(tmp_path):
    import pytest

    from fleetbench.common import ConfigError

    (tmp_path / "mappo-fp32").mkdir()
    with pytest.raises(ConfigError, match="keep: .* exists"):
        bench_train("mappo", "navigation-n4", updates=2, threads=1, precisions=("fp32",), keep=str(tmp_path),
                    extra=TINY, echo=lambda s: None)
