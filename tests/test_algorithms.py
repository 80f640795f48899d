"""Algorithms and trainer: every plugin trains, GAE, log-prob consistency, masks, multipliers,
determinism, exact resume (also after a kill during a checkpoint write), bad input."""

import json
import os
import subprocess
import sys
import time
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from fleetbench.algorithms import (Lagrange, PIDLagrange, algorithm_names, compute_gae,
                        masked_categorical)
from fleetbench.bench.trainer import TIMING_KEYS, train
from fleetbench.bench.identity import resolve
from fleetbench.common import ConfigError

TINY = {"num_envs": "2", "rollout_steps": "10", "chunk_length": "5", "hidden": "16", "ppo_epochs": "2",
        "num_minibatches": "2", "train.eval_envs": "2", "train.eval_every": "0.5", "train.eval_min_steps": "0", "train.checkpoint_every": "1",
        "train.torch_threads": "1", "precision": "fp32"}  # fp32: the exactness checks are float32's


def _rows(run: Path) -> list[dict]:
    return [{k: v for k, v in json.loads(line).items() if k not in TIMING_KEYS} for line in open(run / "metrics.jsonl")]


def _train(tmp_path, algo="sea-mappo", scenario="navigation-n4", seed=0, steps=40, name="run", stop_after=None, **extra):
    spec = resolve(algo, scenario, seed, {**TINY, **extra})
    out = tmp_path / name
    return train(spec, steps, out, progress=False, echo=lambda s: None, stop_after=stop_after), out


EXPECTED = {"mappo", "ea-mappo", "sea-mappo", "mappo-lag", "mappo-pidlag"}


def test_registry_has_the_five_algorithms():
    assert EXPECTED <= set(algorithm_names())


@pytest.mark.parametrize("algo", sorted(EXPECTED))
@pytest.mark.parametrize("scenario", ["navigation-n4", "navigation-n7", "navigation-n14"])
def test_every_algorithm_trains_two_iterations_on_every_scenario(tmp_path, algo, scenario):
    summary, run = _train(tmp_path, algo, scenario, steps=40)
    rows = _rows(run)
    updates = [r for r in rows if r["kind"] == "update"]
    assert len(updates) == 2 and summary["env_steps"] == 40
    assert all(np.isfinite(r["policy_loss"]) and np.isfinite(r["value_loss"]) for r in updates)
    assert any(r["kind"] == "eval" for r in rows) and (run / "DONE").exists()
    if algo.startswith("mappo-") and algo != "mappo":
        assert all(r["lambda"] is not None and r["lambda"] >= 0 for r in updates)


def test_gae_matches_a_hand_computation():
    g, lam = 0.9, 0.8
    # one stream, 4 steps: episode terminates after step 1, a new one is truncated after step 3
    r = torch.tensor([[1.0], [2.0], [3.0], [4.0]])
    v = torch.tensor([[0.5], [0.6], [0.7], [0.8]])
    term = torch.tensor([[0.0], [1.0], [0.0], [0.0]])
    trunc = torch.tensor([[0.0], [0.0], [0.0], [1.0]])
    boot = torch.tensor([[0.0], [0.0], [0.0], [2.0]])
    last = torch.tensor([9.0])  # ignored: the last step is a truncation
    adv, ret = compute_gae(r, v, term, trunc, boot, last, g, lam)
    d3 = 4.0 + g * 2.0 - 0.8  # truncated: bootstrap V(s_T) = 2
    d2 = 3.0 + g * 0.8 - 0.7
    d1 = 2.0 + 0.0 - 0.6  # terminated: no bootstrap
    d0 = 1.0 + g * 0.6 - 0.5
    a3, a2 = d3, d2 + g * lam * d3
    a1 = d1  # the episode ended: nothing flows back across it
    a0 = d0 + g * lam * a1
    np.testing.assert_allclose(adv[:, 0].numpy(), [a0, a1, a2, a3], rtol=1e-6)
    np.testing.assert_allclose(ret.numpy(), (adv + v).numpy())
    # an unfinished episode bootstraps from the value after the rollout
    adv2, _ = compute_gae(r[:1], v[:1], term[:1] * 0, trunc[:1] * 0, boot[:1], torch.tensor([3.0]), g, lam)
    np.testing.assert_allclose(adv2[0, 0].item(), 1.0 + g * 3.0 - 0.5, rtol=1e-6)


@pytest.mark.parametrize("algo", ["mappo", "sea-mappo", "mappo-lag"])
def test_first_minibatch_logprobs_equal_the_stored_ones(tmp_path, algo):
    _, run = _train(tmp_path, algo, "navigation-n7", steps=60)
    rows = [r for r in _rows(run) if r["kind"] == "update"]
    diffs = [r["first_minibatch_max_logp_diff"] for r in rows]
    assert max(diffs) == 0.0, diffs  # float32: the update's recurrence is the rollout's, bit for bit
    # the value clip is anchored at the critic's own rollout-time output, so it starts inactive (up to
    # float32 rounding: a 1-wide output layer takes other GEMM kernels at other batch sizes)
    assert max(r["first_minibatch_max_value_diff"] for r in rows) < 1e-6


def test_cost_advantage_is_centred_not_scaled_and_the_limit_is_per_robot():
    """The cost advantage is centred, never divided by its own std (that turned rare-depletion
    critic noise into unit-variance signal); its scale against the reward's is the reward
    advantages' spread (tests/test_lagrangian.py), absent here. The cost limit is per robot: N x it
    per fleet episode."""
    from fleetbench.bench.trainer import build

    spec = resolve("mappo-lag", "navigation-n4", 0, {**TINY, "cost_limit": "0.05"})
    _, algo = build(spec, "cpu")
    adv_c = torch.tensor([0.0, 0.0, 0.0, 0.02])  # one rare cost event
    out = algo.cost_advantage(adv_c)
    assert abs(float(out.mean())) < 1e-7 and torch.allclose(out.std(), adv_c.std())
    assert algo.multiplier.cost_limit == pytest.approx(0.05 * 4)
    _, algo14 = build(resolve("mappo-pidlag", "navigation-n14", 0, {**TINY, "cost_limit": "0.05"}), "cpu")
    assert algo14.multiplier.cost_limit == pytest.approx(0.05 * 14)


@pytest.mark.parametrize("algo_name", ["mappo-lag", "mappo-pidlag"])
def test_the_lagrangian_scales_its_entropy_bonus_with_the_reward_side(algo_name):
    """The policy maximises (A_r - lambda A_c) / (1 + lambda) + c H: with c fixed, a growing
    multiplier turned the bonus up relative to everything else. The bonus is on the reward side,
    c / (1 + lambda), so the loss's reward : entropy ratio is the same at every lambda."""
    from fleetbench.bench.trainer import build

    _, algo = build(resolve(algo_name, "navigation-n4", 0, dict(TINY)), "cpu")
    base = algo.cfg.entropy_coef
    assert base > 0
    for lam in (0.0, 1.0, 12.0):
        if algo_name == "mappo-lag":
            with torch.no_grad():
                algo.multiplier.param.fill_(lam)
        else:
            algo.multiplier.load_state_dict({**algo.multiplier.state_dict(), "value": lam})
        assert algo.multiplier.value == lam and algo.entropy_coef_now() == pytest.approx(base / (1.0 + lam))
    adv_r, adv_c = torch.tensor([1.0, -1.0]), torch.tensor([0.0, 0.0])
    assert torch.allclose(algo.policy_advantage(adv_r, adv_c), adv_r / 13.0)


def test_advantages_decompose_a_lagrangian_runs_signal_by_battery_and_action(tmp_path):
    """`fleetbench advantages`: one rollout from the checkpoint, nothing trained; the bands partition
    the acting robots' samples, and each band's policy advantage is (A_r - lambda A_c) / (1 + lambda)
    of its own means (the hook is linear). A run without a cost critic is a one-line error."""
    from fleetbench.bench.advantages import advantage_bands
    from fleetbench.common import ConfigError

    _, run = _train(tmp_path, "mappo-lag", scenario="navigation-scarce-n4", steps=40, lambda_init="0.7")
    before = (run / "metrics.jsonl").read_bytes(), sorted(p.name for p in (run / "checkpoints").iterdir())
    res = advantage_bands(run)
    assert ((run / "metrics.jsonl").read_bytes(), sorted(p.name for p in (run / "checkpoints").iterdir())) == before
    assert res["samples"] == sum(b["samples"] for b in res["bands"]) > 0
    lam = res["lambda"]
    assert lam > 0 and res["entropy_coef"] == pytest.approx(0.01 / (1 + lam))
    for b in res["bands"]:
        assert b["samples"] == b["null"]["samples"] + b["move"]["samples"]
        for k in ("null", "move"):
            if b[k]["samples"]:
                assert b[k]["comb"] == pytest.approx((b[k]["a_r"] - lam * b[k]["a_c"]) / (1 + lam), abs=1e-5)
    assert -1 <= res["corr_policy_advantage_with_minus_cost"] <= 1
    _, plain = _train(tmp_path, "mappo", steps=20, name="plain")
    with pytest.raises(ConfigError, match="no cost critic"):
        advantage_bands(plain)


def test_masked_actions_are_never_sampled_nor_given_probability():
    torch.manual_seed(0)
    logits = torch.randn(2000, 5) * 3
    mask = torch.rand(2000, 5) > 0.5
    mask[:, 0] = True
    logp, p = masked_categorical(logits, mask)
    assert (p[~mask] == 0).all() and torch.allclose(p.sum(-1), torch.ones(2000))
    samples = torch.multinomial(p, 50, replacement=True)
    assert mask.gather(1, samples).all()
    bad = mask.clone()
    bad[7] = False
    with pytest.raises(ValueError, match="no valid action"):
        masked_categorical(logits, bad)
    # and the gradient through a masked softmax with entropy stays finite
    lg = logits.clone().requires_grad_(True)
    lp, pp = masked_categorical(lg, mask)
    (-(pp * lp).sum(-1).mean()).backward()
    assert torch.isfinite(lg.grad).all()


def test_sea_mappo_acts_only_within_the_simulator_mask(tmp_path):
    spec = resolve("sea-mappo", "navigation-n4", 0, {**TINY, "env.mask": "threshold"})
    from fleetbench.bench.trainer import build

    env, algo = build(spec, "cpu")
    r = env.reset()
    env.battery[:, :2] = 0.152  # below b_mask: only null allowed for these robots
    r = env.current()
    algo.begin(r)
    for _ in range(20):
        a = algo.act(r)  # sampling, as in training
        assert r.action_mask[np.arange(2)[:, None], np.arange(4)[None], a].all()
        r = env.step(a)
        assert r.info["mask_overrides"].sum() == 0


def test_lagrange_multiplier_rises_above_the_limit_and_falls_below():
    for mult in (Lagrange(cost_limit=1.0, lambda_init=0.5, lambda_lr=0.05, upper=10.0),
                 PIDLagrange(cost_limit=1.0, kp=0.1, ki=0.05, kd=0.01, delay=3, ema=0.5, upper=10.0, lambda_init=0.5)):
        values = [mult.value]
        for _ in range(20):
            values.append(mult.update(3.0))  # cost above the limit
        assert values[-1] > values[0] and all(v >= 0 for v in values)
        high = values[-1]
        for _ in range(200):
            v = mult.update(0.0)  # below the limit
            assert v >= 0.0
        assert v < high and v >= 0.0
        state = mult.state_dict()
        clone = type(mult)(**{"cost_limit": 1.0, "lambda_init": 0.0, "lambda_lr": 0.05, "upper": 10.0}) \
            if isinstance(mult, Lagrange) else PIDLagrange(1.0, 0.1, 0.05, 0.01, 3, 0.5, 10.0)
        clone.load_state_dict(state)
        assert clone.value == mult.value and clone.update(2.0) == mult.update(2.0)


def test_gru_scan_matches_nn_gru_and_its_backward_is_exact():
    """The written-out recurrence is nn.GRU's (an episode start resets the state mid-chunk), and its
    hand-written backward pass is the true gradient (gradcheck in float64)."""
    from fleetbench.algorithms.core import RecurrentNet, _GRUScan

    torch.manual_seed(0)
    net = RecurrentNet(13, 32, 5, 1.0)
    x, h0 = torch.randn(6, 10, 13), torch.randn(6, 32) * 0.1
    starts = torch.zeros(6, 10)
    starts[0, 0] = starts[2, 4] = starts[5, 9] = 1
    with torch.no_grad():
        ref = []
        for c in range(6):  # nn.GRU one chunk at a time, cut where an episode starts
            h, ys = h0[c:c + 1][None], []
            z = torch.relu(net.inp(x[c:c + 1]))
            for t in range(10):
                h = h * (1 - starts[c, t])
                y, h = net.gru(z[:, t:t + 1], h)
                ys.append(y)
            ref.append(net.out(torch.relu(net.mid(torch.cat(ys, 1)))))
        assert (net.sequence(x, h0, starts) - torch.cat(ref)).abs().max() < 1e-5
        h, outs = h0.clone(), []  # step by step equals the sequence, bit for bit
        for t in range(10):
            o, h = net.step(x[:, t], h * (1 - starts[:, t:t + 1]))
            outs.append(o)
        assert torch.equal(torch.stack(outs, 1), net.sequence(x, h0, starts))
    d = dict(dtype=torch.float64)
    gi = torch.randn(4, 3, 15, **d, requires_grad=True)
    h = torch.randn(3, 5, **d, requires_grad=True)
    keep = (torch.rand(4, 3, 1) > 0.3).double()
    w, b = torch.randn(15, 5, **d, requires_grad=True), torch.randn(15, **d, requires_grad=True)
    assert torch.autograd.gradcheck(lambda *a: _GRUScan.apply(*a), (gi, h, keep, w, b))


def test_bf16_precision_is_close_to_fp32_and_deterministic(tmp_path):
    """``precision=bf16`` (bfloat16 passes): the same weights give nearly fp32's outputs, the update's
    first minibatch nearly reproduces the rollout's log-probs, and a seed still fixes every metric."""
    from fleetbench.algorithms.core import RecurrentNet

    torch.manual_seed(0)
    net = RecurrentNet(13, 64, 5, 1.0)
    x, h0 = torch.randn(8, 10, 13), torch.zeros(8, 64)
    starts = torch.zeros(8, 10)
    starts[:, 0] = 1
    ref = net.sequence(x, h0, starts)
    net.bf16 = True
    low = net.sequence(x, h0, starts)
    assert low.dtype == torch.float32
    assert 0 < (low - ref).abs().max() < 0.05  # bf16 really ran, and stayed close
    _, a = _train(tmp_path, "sea-mappo", "navigation-n7", steps=60, name="a", precision="bf16")
    _, b = _train(tmp_path, "sea-mappo", "navigation-n7", steps=60, name="b", precision="bf16")
    rows = _rows(a)
    assert rows == _rows(b)
    diffs = [r["first_minibatch_max_logp_diff"] for r in rows if r["kind"] == "update"]
    assert max(diffs) < 0.01, diffs


def test_mappo_critic_sees_the_batteries_its_actor_does_not():
    """The paper's global state holds every battery (3.2, 4.4): standard MAPPO's critic gets it, and
    only EA-MAPPO's actor observation adds the energy fields."""
    from fleetbench.bench.trainer import build

    _, mappo = build(resolve("mappo", "navigation-n4", 0, TINY), "cpu")
    _, ea = build(resolve("ea-mappo", "navigation-n4", 0, TINY), "cpu")
    spec = mappo.spec
    assert mappo.state_dim == ea.state_dim == spec.state_dim
    assert mappo.obs_dim < ea.obs_dim == spec.obs_dim
    _, blind = build(resolve("mappo", "navigation-n4", 0, {**TINY, "critic_energy_obs": "false"}), "cpu")
    assert blind.state_dim < spec.state_dim


def test_a_run_made_before_a_config_field_existed_is_still_the_same_run(tmp_path):
    """Committed results outlive code changes that add a config field with a default that keeps the
    old behaviour; a changed value is another run."""
    from fleetbench.bench.matrix import Job, job_status
    from fleetbench.common.rundir import config_digest

    summary, run = _train(tmp_path, steps=40)
    meta = json.loads((run / "config.json").read_text())
    del meta["algo_config"]["entropy_coef"], meta["trainer_config"]["early_stop_patience"]  # fields it predates
    meta["config_hash"] = config_digest(meta)  # what the older code recorded: the hash of what it wrote
    (run / "config.json").write_text(json.dumps(meta))
    spec = resolve("sea-mappo", "navigation-n4", 0, TINY)
    assert spec.same_run(meta)
    more, _ = _train(tmp_path, steps=60)  # resumes into the old directory
    assert more["resumed"] and more["env_steps"] == 60
    job = Job("sea-mappo", "navigation-n4", 0, 60, tuple(sorted(TINY.items())))
    assert job_status(job, tmp_path / "x") == "new"
    meta["algo_config"]["lr"] = 1.0  # another value: another run
    meta["config_hash"] = config_digest(meta)
    (run / "config.json").write_text(json.dumps(meta))
    assert not spec.same_run(meta)
    with pytest.raises(ConfigError, match="another config"):
        _train(tmp_path, steps=80)
    del meta["algo_config"]["lr"]
    meta["algo_config"]["entropy_coef"] = 0.5  # the run used a value that is not today's default
    assert not spec.same_run(meta)


def test_a_run_or_study_of_another_revision_of_its_arm_is_not_this_arms(tmp_path, monkeypatch):
    """A change to what an arm learns bumps its revision (docs/algorithms.md, "Revisions"): its old
    runs are then refused by a resume, a matrix and a profile's tuned_from, each in one line, and
    the runs known to predate the Lagrangian entropy fix are stamped as revision 0."""
    import dataclasses

    from fleetbench.algorithms.variants import MAPPOLag
    from fleetbench.bench.matrix import Job, job_status
    from fleetbench.bench.reproduce import profile, tuned_settings
    from fleetbench.bench.identity import algorithm_revision

    _, run = _train(tmp_path, algo="mappo-lag", steps=40)
    meta = json.loads((run / "config.json").read_text())
    assert meta["versions"]["algorithm_revision"] == algorithm_revision(meta) == MAPPOLag.revision == 1
    spec = resolve("mappo-lag", "navigation-n4", 0, TINY)
    assert spec.same_run(meta)
    old = {**meta, "versions": {k: v for k, v in meta["versions"].items() if k != "algorithm_revision"}}
    assert algorithm_revision(old) == 1 and spec.same_run(old)  # made before revisions were recorded
    shared = {"hidden": "128", "ppo_epochs": "5", "train.eval_every": "0.05"}
    for algo in ("ea-mappo", "sea-mappo", "mappo-lag", "mappo-pidlag", "mappo-replace-penalty"):
        (tmp_path / "t" / algo).mkdir(parents=True)
        (tmp_path / "t" / algo / "tuning.json").write_text(json.dumps({
            "overrides": shared, "confirmation": {"winner_params": {}}, "versions": {"algorithm_revision": 1}}))
    p = dataclasses.replace(profile("answer"), tuned_from=str(tmp_path / "t"))
    assert set(tuned_settings(p)) == {"ea-mappo", "sea-mappo", "mappo-lag", "mappo-pidlag", "mappo-replace-penalty"}

    monkeypatch.setattr(MAPPOLag, "revision", 2)  # the arm changed (MAPPO-PID-Lag inherits it)
    assert not spec.same_run(meta)
    with pytest.raises(ConfigError, match=r"^run: .*\(trained by revision 1 of mappo-lag; this fleetbench's is 2"):
        _train(tmp_path, algo="mappo-lag", steps=60)
    job = Job("mappo-lag", "navigation-n4", 0, 40, tuple(sorted(TINY.items())))
    (tmp_path / "m" / "mappo-lag" / "navigation-n4").mkdir(parents=True)
    run.rename(tmp_path / "m" / "mappo-lag" / "navigation-n4" / "seed0")
    with pytest.raises(ConfigError, match=r"^matrix: .*revision 1 of mappo-lag"):
        job_status(job, tmp_path / "m")
    with pytest.raises(ConfigError, match=r"^tuned_from: .*mappo-lag/tuning.json tuned revision 1 of mappo-lag, "
                                          r"this fleetbench runs revision 2"):
        tuned_settings(p)
    monkeypatch.undo()
    root = Path(__file__).parents[1] / "results"
    stamped = [json.loads(f.read_text()) for d in ("tuning-unscaled-entropy", "pilot-limits-unscaled-entropy")
               for f in sorted((root / d).rglob("*.json")) if f.name in ("config.json", "tuning.json")]
    assert len(stamped) == 25 and {algorithm_revision(m) for m in stamped} == {0}


def test_same_seed_same_metrics_other_seed_differs(tmp_path):
    _, a = _train(tmp_path, seed=3, name="a")
    _, b = _train(tmp_path, seed=3, name="b")
    _, c = _train(tmp_path, seed=4, name="c")
    assert _rows(a) == _rows(b)
    assert _rows(a) != _rows(c)


def test_resume_matches_an_uninterrupted_run_exactly(tmp_path):
    _, full = _train(tmp_path, "mappo-lag", steps=80, name="full", **{"train.checkpoint_every": "3"})
    s1, part = _train(tmp_path, "mappo-lag", steps=80, name="part", stop_after=2, **{"train.checkpoint_every": "3"})
    assert s1["paused"] and not (part / "DONE").exists()
    summary, part = _train(tmp_path, "mappo-lag", steps=80, name="part", **{"train.checkpoint_every": "3"})
    assert summary["resumed"] and (part / "DONE").exists()
    assert _rows(part) == _rows(full)
    # a finished run given a larger budget continues (and says so)
    summary, part = _train(tmp_path, "mappo-lag", steps=120, name="part", **{"train.checkpoint_every": "3"})
    assert summary["resumed"] and summary["env_steps"] == 120


IMITATE = {"train.imitation_iters": "3", "train.imitation_rollouts": "2", "train.imitation_minibatches": "40",
           "train.imitation_batch": "8", "train.imitation_lr": "0.01"}


def test_an_imitation_warm_start_learns_the_teacher_and_resumes_exactly(tmp_path):
    _, full = _train(tmp_path, steps=60, name="full", **IMITATE)
    rows = [r for r in _rows(full) if r["kind"] == "imitation"]
    assert [r["iteration"] for r in rows] == [1, 2, 3] and [r["beta"] for r in rows] == [1.0, 0.5, 0.25]
    assert [r["teacher_env_steps"] for r in rows] == [40, 80, 120]  # 2 rollouts x 2 envs x 10 steps each
    assert rows[-1]["accuracy"] > rows[0]["accuracy"] + 0.05 and rows[-1]["loss"] < rows[0]["loss"]
    assert [r["kind"] for r in _rows(full)][:3] == ["imitation"] * 3  # before any RL update
    # the imitation is checkpointed (update 0); a run paused after one RL update continues exactly
    s1, part = _train(tmp_path, steps=60, name="part", stop_after=1, **IMITATE)
    assert s1["paused"] and s1["imitation_env_steps"] == 120
    summary, part = _train(tmp_path, steps=60, name="part", **IMITATE)
    assert summary["resumed"] and _rows(part) == _rows(full)
    # and the warm start changes the actor the RL phase starts from
    _, plain = _train(tmp_path, steps=60, name="plain")
    first = lambda run: next(r for r in _rows(run) if r["kind"] == "update")  # noqa: E731
    assert first(plain)["train_goal_completion"] != first(full)["train_goal_completion"] or \
        first(plain)["policy_loss"] != first(full)["policy_loss"]


def test_critic_warmup_holds_the_actor_still_and_only_then(tmp_path):
    from fleetbench.bench.trainer import build

    spec = resolve("sea-mappo", "navigation-n4", 0, {**TINY, "critic_warmup_updates": "2"})
    env, algo = build(spec, "cpu")
    result = env.reset()
    algo.begin(result)
    snap = lambda net: [p.detach().clone() for p in net.parameters()]  # noqa: E731
    for k in range(3):
        a0, c0 = snap(algo.actor), snap(algo.critic)
        for _ in range(algo.rollout_length):
            actions = algo.act(result)
            result = env.step(actions)
            algo.observe(result)
        algo.update(result)
        actor_moved = any(not torch.equal(p, q) for p, q in zip(a0, algo.actor.parameters()))
        critic_moved = any(not torch.equal(p, q) for p, q in zip(c0, algo.critic.parameters()))
        assert critic_moved and actor_moved == (k >= 2), k
    assert algo.state_dict()["updates_done"] == 3


def test_imitation_needs_a_scripted_teacher():
    from fleetbench import scenarios
    from fleetbench.bench.imitation import check_supported
    from fleetbench.scenarios import NavigationEnv

    class NoTeacher(NavigationEnv):
        scripted_policy = None

    spec = resolve("sea-mappo", "navigation-n4", 0, {**TINY, **IMITATE})
    env = NoTeacher(scenarios.scenario_config("navigation-n4"), num_envs=1, seed=0, name="no-teacher")
    with pytest.raises(ConfigError, match=r"^train.imitation_iters: scenario 'navigation-n4' has no scripted_policy"):
        check_supported(spec, env, object())
    with pytest.raises(ConfigError, match=r"^train.imitation_iters: algorithm 'sea-mappo' has no imitation_loss"):
        check_supported(spec, scenarios.make("navigation-n4"), object())
    with pytest.raises(ConfigError, match=r"^train.imitation_batch: must be >= 1, got 0"):
        resolve("sea-mappo", "navigation-n4", 0, {"train.imitation_batch": "0"})


def _cli(args, env=None):
    return subprocess.run([sys.executable, "-m", "fleetbench", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, cwd=Path(__file__).parents[1])


def _tiny_sets(extra=()) -> list[str]:
    """TINY as --set flags, with ``extra``'s --set values in place of TINY's (a key is given once)."""
    mine = dict(x.split("=", 1) for x in extra[1::2]) if extra else {}
    return [x for k, v in {**TINY, **mine}.items() for x in ("--set", f"{k}={v}")]


def _cli_train(out, steps, env=None, extra=()):
    sets, extra = _tiny_sets(extra), ()
    return _cli(["train", "--algo", "sea-mappo", "--scenario", "navigation-n4", "--steps", str(steps), "--out", str(out),
                 "--quiet", *sets, *extra], env)


def test_kill_during_a_checkpoint_write_then_resume_is_exact(tmp_path):
    ref = tmp_path / "ref"
    assert _cli_train(ref, 100).returncode == 0
    run = tmp_path / "killed"
    p = _cli_train(run, 100, env={"FLEETBENCH_CRASH_DURING_CHECKPOINT": "3"})
    assert p.returncode == 17  # died half-way through writing checkpoint 3
    assert sorted(c.name for c in (run / "checkpoints").glob("ckpt_*.pt")) == ["ckpt_0000001.pt", "ckpt_0000002.pt"]
    p = _cli_train(run, 100)
    assert p.returncode == 0 and "resumed at update 2" in p.stderr
    assert _rows(run) == _rows(ref)


def test_kills_at_random_moments_leave_the_log_of_an_uninterrupted_run(tmp_path):
    """A tiny run killed again and again (kill -9 at seeded random moments, and inside log-row and
    checkpoint writes, the final one included), resumed each time: its log ends up identical to
    an uninterrupted run's, with no duplicated, interleaved or torn rows."""
    import random

    extra = ("--set", "train.checkpoint_every=2")
    ref = tmp_path / "ref"
    assert _cli_train(ref, 160, extra=extra).returncode == 0
    run = tmp_path / "killed"
    rng = random.Random(7)
    hooks = [{"FLEETBENCH_CRASH_DURING_LOG": "1"}, None, {"FLEETBENCH_CRASH_DURING_CHECKPOINT": "4"}, None,
             {"FLEETBENCH_CRASH_DURING_LOG": "3"}, None, {"FLEETBENCH_CRASH_DURING_CHECKPOINT": "8"}, None]
    args = [sys.executable, "-m", "fleetbench", "train", "--algo", "sea-mappo", "--scenario", "navigation-n4",
            "--steps", "160", "--out", str(run), "--quiet", *_tiny_sets(extra)]
    kills = 0
    for hook in hooks:
        if (run / "DONE").exists():
            break
        if hook is not None:
            p = subprocess.run(args, env={**os.environ, **hook}, cwd=Path(__file__).parents[1], capture_output=True)
            kills += p.returncode in (17, 18)
            continue
        def stamp():
            try:
                st = (run / "metrics.jsonl").stat()
                return st.st_size, st.st_mtime_ns
            except FileNotFoundError:
                return None

        before = stamp()
        p = subprocess.Popen(args, cwd=Path(__file__).parents[1], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 60  # start the clock once this process touches the log (it is training)
        while time.time() < deadline and p.poll() is None and stamp() == before:
            time.sleep(0.02)
        time.sleep(rng.uniform(0.0, 1.5))
        if p.poll() is None:
            p.kill()
            kills += 1
        p.wait()
    assert kills >= 5
    assert _cli_train(run, 160, extra=extra).returncode == 0
    assert _rows(run) == _rows(ref)


def test_bad_input_is_one_line_exit_2_and_nothing_overwritten(tmp_path):
    run = tmp_path / "r"
    assert _cli_train(run, 20).returncode == 0
    before = (run / "metrics.jsonl").read_bytes()
    cases = [
        (["train", "--algo", "ppo-magic", "--scenario", "navigation-n4", "--steps", "10"], "argument --algo: invalid choice"),
        (["train", "--algo", "mappo", "--scenario", "navigation-n99", "--steps", "10"], "argument --scenario: invalid choice"),
        (["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "10", "--set", "lr=-1"], "lr: must be > 0"),
        (["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "10", "--set", "colour=red"], "unknown config key"),
        (["train", "--algo", "sea-mappo", "--scenario", "navigation-n4", "--steps", "10", "--set", "env.b_mask=0.1"], "b_mask"),
        (["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "10", "--set", "num_minibatches=7"],
         "num_minibatches"),
        (["train", "--algo", "sea-mappo", "--scenario", "navigation-n4", "--steps", "10", "--set", "env.mask=off"], "env.mask"),
        (["train", "--algo", "mappo", "--scenario", "navigation-n4", "--steps", "10", "--set", "precision=fp16"],
         "precision: must be 'fp32', 'bf16' or 'auto'"),
    ]
    for args, needle in cases:
        p = _cli(args + ["--out", str(tmp_path / "x")])
        assert p.returncode == 2, (args, p.stderr)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], (args, p.stderr)
    # a checkpoint from another fleet size
    other = tmp_path / "n7"
    sets = [x for k, v in TINY.items() for x in ("--set", f"{k}={v}")]
    assert _cli(["train", "--algo", "sea-mappo", "--scenario", "navigation-n7", "--steps", "20", "--out", str(other),
                 "--quiet", *sets]).returncode == 0
    ck7 = next((other / "checkpoints").glob("ckpt_*.pt"))
    ck4 = next((run / "checkpoints").glob("ckpt_*.pt"))
    ck4_bytes = ck4.read_bytes()
    ck4.write_bytes(ck7.read_bytes())
    p = _cli_train(run, 40)
    assert p.returncode == 2 and "navigation-n7" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    # a corrupted checkpoint
    ck4.write_bytes(b"garbage")
    p = _cli_train(run, 40)
    assert p.returncode == 2 and "corrupted" in p.stderr
    assert ck4.read_bytes() == b"garbage" and (run / "metrics.jsonl").read_bytes() == before  # nothing touched
    ck4.write_bytes(ck4_bytes)
    # another config in the same directory
    p = _cli_train(run, 40, extra=("--set", "lr=0.001"))
    assert p.returncode == 2 and "another config" in p.stderr


def test_third_party_plugin_registers_through_an_entry_point(tmp_path):
    pkg = tmp_path / "site"
    (pkg / "my_plugin").mkdir(parents=True)
    (pkg / "my_plugin" / "__init__.py").write_text(textwrap.dedent('''
        from dataclasses import dataclass
        from fleetbench.algorithms import MAPPO, MAPPOConfig, register_algorithm

        @dataclass(frozen=True)
        class GreedyConfig(MAPPOConfig):
            entropy_coef: float = 0.0

        @register_algorithm("greedy-mappo", GreedyConfig)
        class GreedyMAPPO(MAPPO):
            pass
    '''))
    dist = pkg / "my_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[fleetbench.algorithms]\ngreedy-mappo = my_plugin\n")
    code = ("from fleetbench import algorithms; print(algorithms.algorithm_names()); "
            "print(algorithms.algorithm_config('greedy-mappo').entropy_coef)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": f"{pkg}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"},
                       cwd=Path(__file__).parents[1])
    assert p.returncode == 0, p.stderr
    assert "greedy-mappo" in p.stdout and "0.0" in p.stdout.splitlines()[-1]


# --- run integrity (the run-directory issue; partial) ---------------------------------------------

def test_a_fresh_start_writes_a_fresh_log(tmp_path):
    """A run killed before its first checkpoint restarts fresh: the stale rows are not kept."""
    _, ref = _train(tmp_path, steps=40, name="ref")
    _, run = _train(tmp_path, steps=40, name="run")
    for p in (run / "checkpoints").iterdir():
        p.unlink()
    (run / "DONE").unlink()
    _train(tmp_path, steps=40, name="run")
    assert _rows(run) == _rows(ref)


def test_a_finished_run_without_done_is_marked_done(tmp_path):
    _, run = _train(tmp_path, steps=40)
    rows = _rows(run)
    (run / "DONE").unlink()  # killed between the final checkpoint and DONE
    _train(tmp_path, steps=40)
    assert (run / "DONE").exists() and _rows(run) == rows


def test_resume_never_extends_a_cut_log(tmp_path):
    """A log cut mid-line below the checkpoint's length: no NUL padding, whole lines kept, a warning."""
    _, run = _train(tmp_path, steps=40, stop_after=1)
    log = run / "metrics.jsonl"
    data = log.read_bytes()
    log.write_bytes(data[: len(data) - 7])  # a torn last line
    said = []
    spec = resolve("sea-mappo", "navigation-n4", 0, TINY)
    train(spec, 40, run, progress=False, echo=said.append)
    raw = log.read_bytes()
    assert b"\x00" not in raw
    assert all(json.loads(line) for line in raw.decode().splitlines())
    assert any("warning" in s and "lost" in s for s in said)


def test_a_second_process_cannot_share_a_run_directory(tmp_path):
    """Two real processes: while this one holds the run's lock, `fleetbench train` on it exits 2
    with a one-line error and writes nothing."""
    import fcntl

    run = tmp_path / "run"
    run.mkdir()
    with open(run / ".lock", "a+") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        held.write("pid 1234")
        held.flush()
        p = subprocess.run([sys.executable, "-m", "fleetbench", "train", "--algo", "mappo", "--scenario", "navigation-n4",
                            "--steps", "20", "--out", str(run), "--quiet",
                            *[a for k, v in TINY.items() for a in ("--set", f"{k}={v}")]],
                           capture_output=True, text=True, cwd=Path(__file__).parents[1])
    assert p.returncode == 2, p.stderr
    assert "in use by pid 1234" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert sorted(x.name for x in run.iterdir()) == [".lock"]


@pytest.mark.parametrize("key,value", [("env.step_size", "inf"), ("env.energy_cost_multiplier", "nan"), ("lr", "inf")])
def test_non_finite_settings_are_rejected(key, value):
    with pytest.raises(ConfigError, match="must be finite"):
        resolve("sea-mappo", "navigation-n4", 0, {key: value})


@pytest.mark.parametrize("seed", [-1, 1.5, True])
def test_seeds_are_validated(seed):
    with pytest.raises(ConfigError, match="seed"):
        resolve("sea-mappo", "navigation-n4", seed, {})


def test_a_corrupt_latest_checkpoint_falls_back_to_the_previous_one(tmp_path):
    """Checkpoints carry a checksum and the newest two are kept: one changed byte in the newest is
    caught, the run resumes from the previous one with a warning, and ends as an uninterrupted run."""
    _, ref = _train(tmp_path, steps=60, name="ref")
    _, run = _train(tmp_path, steps=60, name="run", stop_after=2)
    cks = sorted((run / "checkpoints").glob("ckpt_*.pt"))
    assert [c.name for c in cks] == ["ckpt_0000001.pt", "ckpt_0000002.pt"]
    raw = bytearray(cks[-1].read_bytes())
    raw[-100] ^= 0xFF  # a silent change inside the payload (a weight, say)
    cks[-1].write_bytes(bytes(raw))
    said = []
    spec = resolve("sea-mappo", "navigation-n4", 0, TINY)
    summary = train(spec, 60, run, progress=False, echo=said.append)
    assert any("checksum" in s and "falling back to ckpt_0000001.pt" in s for s in said), said
    assert summary["update"] == 3 and _rows(run) == _rows(ref)


class _Evil:
    def __reduce__(self):
        import os

        return (os.system, ("touch /tmp/fleetbench_pwned",))


def test_checkpoints_load_weights_only_and_never_run_pickled_code(tmp_path):
    """A run directory made by someone else cannot run code through its checkpoint: loading is
    weights_only (numpy state is stored as tensors), and a pickled object is refused in one line."""
    import hashlib
    import io

    import torch

    from fleetbench.common.rundir import CHECKPOINT_MAGIC

    run = tmp_path / "run"
    assert _cli_train(run, 20).returncode == 0
    assert _cli_train(run, 40).returncode == 0  # resumes from a weights-only load
    buf = io.BytesIO()
    torch.save({"format": 1, "evil": _Evil()}, buf)
    blob = buf.getvalue()
    newest = run / "checkpoints" / "ckpt_9999999.pt"
    newest.write_bytes(CHECKPOINT_MAGIC + hashlib.sha256(blob).hexdigest().encode() + b"\n" + blob)
    marker = Path("/tmp/fleetbench_pwned")
    marker.unlink(missing_ok=True)
    p = _cli(["eval", "--run", str(run), "--episodes", "2"])  # eval refuses the newest, falls back to a valid one
    assert p.returncode == 0 and "pickled objects" in p.stderr and "falling back" in p.stderr, p.stderr
    p = _cli_train(run, 60)  # resume falls back to the newest valid checkpoint, with a warning
    assert p.returncode == 0 and "ckpt_9999999" in p.stderr, p.stderr
    for ck in (run / "checkpoints").glob("ckpt_000*.pt"):  # only the pickled one left: refused in one line
        ck.unlink()
    p = _cli(["eval", "--run", str(run), "--episodes", "2"])
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "pickled objects" in p.stderr
    assert not marker.exists()


def test_precision_auto_is_detected_from_cpu_flags_and_recorded_resolved(tmp_path):
    from fleetbench.common.hardware import has_bf16_matrix_units, resolve_precision

    amx, plain = tmp_path / "amx", tmp_path / "plain"
    amx.write_text("processor\t: 0\nflags\t\t: fpu sse avx2 avx512f amx_tile amx_bf16\n")
    plain.write_text("processor\t: 0\nflags\t\t: fpu sse avx2 avx512f\n")
    assert has_bf16_matrix_units(amx) and not has_bf16_matrix_units(plain)
    assert resolve_precision("auto", "cpu", amx) == "bf16" and resolve_precision("auto", "cpu", plain) == "fp32"
    assert resolve_precision("auto", "cuda", plain) == "bf16" and resolve_precision("fp32", "cuda", amx) == "fp32"
    spec = resolve("mappo", "navigation-n4", 0, {**TINY, "precision": "auto"})
    assert spec.algo_cfg.precision in ("fp32", "bf16")  # what the run's config.json records


def test_a_run_records_the_cpu_it_started_on_and_a_run_without_that_record_is_still_the_same_run(tmp_path):
    """The same config trains at another speed (and in bf16 under auto) on another kind of CPU, so
    config.json names the CPU, as `lscpu` would; the record is not part of what makes two runs the
    same run, so runs made before it was recorded stay valid."""
    from fleetbench.common.hardware import cpu_description

    zen5 = tmp_path / "zen5"
    zen5.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\n"
                    "model name\t: AMD EPYC\nflags\t\t: fpu avx2 avx512f avx512_bf16\n"
                    "processor\t: 1\ncpu family\t: 99\nmodel name\t: other\n")
    d = cpu_description(zen5)
    assert (d["model_name"], d["family"], d["model"], d["avx512"], d["bf16_matrix_units"]) == \
        ("AMD EPYC", "26", "2", True, True)  # the first processor's lines, and its flags
    none = cpu_description(tmp_path / "absent")
    assert none["family"] is None and none["model"] is None and not none["avx512"] and none["cores"] >= 1
    _, run = _train(tmp_path, algo="mappo", steps=40)
    meta = json.loads((run / "config.json").read_text())
    assert meta["cpu"] == cpu_description() and meta["cpu"]["cores"] >= 1
    spec = resolve("mappo", "navigation-n4", 0, TINY)
    field_by_field = {k: v for k, v in meta.items() if k not in ("cpu", "config_hash")}
    assert spec.same_run(meta) and spec.same_run(field_by_field)


@pytest.mark.skipif(not __import__("torch").cuda.is_available(), reason="no CUDA device on this machine")
def test_cuda_training_runs_and_its_checkpoint_evaluates_on_the_cpu(tmp_path):
    """The CUDA path: a tiny run trains on the GPU (precision auto resolves to bf16 there), its
    losses are finite, and its checkpoint loads and evaluates on the CPU. (Sampling uses the
    CUDA generator, so the numbers are not the CPU run's.)"""
    from fleetbench.bench.policy_io import eval_run

    spec = resolve("sea-mappo", "navigation-n4", 0, {**TINY, "precision": "auto"}, device="cuda")
    assert spec.algo_cfg.precision == "bf16"
    train(spec, 40, tmp_path / "gpu", device="cuda", progress=False, echo=lambda s: None)
    rows = [r for r in _rows(tmp_path / "gpu") if r["kind"] == "update"]
    assert len(rows) == 2 and all(np.isfinite(r["value_loss"]) and np.isfinite(r["policy_loss"]) for r in rows)
    res = eval_run(tmp_path / "gpu", episodes=2, write=False)
    assert 0.0 <= res["goal_completion"] <= 1.0


def test_a_metrics_row_is_on_disk_as_soon_as_it_is_logged(tmp_path):
    """Logs you can watch: a second reader (tail -f, the matrix's progress) sees every row the
    moment it is logged, not at the next checkpoint."""
    from fleetbench.bench.trainer import _log

    path = tmp_path / "metrics.jsonl"
    with open(path, "a") as log, open(path) as reader:
        for k in range(3):
            _log(log, {"kind": "update", "update": k, "env_steps": 10 * k}, None)
            assert json.loads(reader.readline())["update"] == k


def test_the_plugin_hooks_entropy_schedule_budget_and_advantage_normalisation(tmp_path):
    """The ippo example's entropy decay reads the run's budget through ``entropy_coef_now``; an
    override of ``normalize_advantage`` sees the raw GAE advantages (before standardisation)."""
    from fleetbench.algorithms import MAPPO, MAPPOConfig, register_algorithm

    spec = resolve("ippo", "navigation-n4", 0, {**TINY, "entropy_final": "0"})
    train(spec, 4 * 20, tmp_path / "decay", progress=False, echo=lambda s: None)
    coefs = [r["entropy_coef"] for r in _rows(tmp_path / "decay") if r["kind"] == "update"]
    assert np.allclose(coefs, [0.01, 0.01 * 2 / 3, 0.01 / 3, 0.0])
    seen = {}

    @register_algorithm("raw-advantage-mappo", MAPPOConfig)
    class Raw(MAPPO):
        def normalize_advantage(self, adv_r):
            seen["std"] = float(adv_r.std())
            return adv_r

        def policy_advantage(self, adv_r, adv_c):
            seen["policy_std"] = float(adv_r.std())
            return adv_r

    train(resolve("raw-advantage-mappo", "navigation-n4", 0, TINY), 20, tmp_path / "raw", progress=False,
          echo=lambda s: None)
    assert seen["std"] == seen["policy_std"] and abs(seen["std"] - 1.0) > 0.05  # not standardised


def test_a_short_run_evaluates_at_most_every_eval_min_steps_and_a_protocol_at_its_cadence(tmp_path):
    """The default floor keeps a short run from evaluating after every update; 0 (what profiles and
    studies set) evaluates exactly every eval_every; the last update always evaluates; early
    stopping keeps its cadence; and the floor is not part of the run's identity (learning is the same)."""
    evals = lambda run: [r["update"] for r in _rows(run) if r["kind"] == "eval"]  # noqa: E731
    # 20 env steps per update, 6 updates, eval_every 0.5 -> every 3 updates
    _, every = _train(tmp_path, steps=120, name="every")
    _, floor = _train(tmp_path, steps=120, name="floor", **{"train.eval_min_steps": "100"})  # >= 5 updates apart
    _, last = _train(tmp_path, steps=120, name="last", **{"train.eval_min_steps": "16000"})
    _, stop = _train(tmp_path, steps=120, name="stop", **{"train.eval_min_steps": "16000",
                                                         "train.early_stop_patience": "50"})
    assert evals(every) == [3, 6] and evals(floor) == [5, 6] and evals(last) == [6] and evals(stop) == [3, 6]
    updates = lambda run: [r for r in _rows(run) if r["kind"] == "update"]  # noqa: E731
    assert updates(every) == updates(floor) == updates(last)  # the same learning, fewer evaluations
    spec = resolve("sea-mappo", "navigation-n4", 0, {**TINY, "train.eval_min_steps": "16000"})
    assert spec.config_hash() == resolve("sea-mappo", "navigation-n4", 0, TINY).config_hash()
    assert "eval_min_steps" in json.loads((floor / "config.json").read_text())["trainer_config"]


def test_train_csv_holds_the_logs_rows_also_after_a_resume(tmp_path):
    """`train.csv=true` writes updates.csv and evals.csv beside metrics.jsonl, the same rows and
    values; after a stop and a resume they hold exactly the log's rows (not part of the run's identity)."""
    import csv

    _train(tmp_path, steps=80, name="csv", stop_after=1, **{"train.csv": "true"})
    _, run = _train(tmp_path, steps=80, name="csv", **{"train.csv": "true"})
    log = [json.loads(line) for line in open(run / "metrics.jsonl")]
    for kind, name in (("update", "updates.csv"), ("eval", "evals.csv")):
        rows = list(csv.DictReader(open(run / name)))
        want = [r for r in log if r["kind"] == kind]
        assert len(rows) == len(want) > 0
        for got, r in zip(rows, want):
            for k, v in r.items():
                if k == "kind":
                    continue
                assert (got[k] == "" and v is None) or (isinstance(v, (int, float)) and float(got[k]) == float(v)) \
                    or got[k] == str(v), (k, got[k], v)
    assert resolve("sea-mappo", "navigation-n4", 0, {**TINY, "train.csv": "true"}).config_hash() == \
        resolve("sea-mappo", "navigation-n4", 0, TINY).config_hash()
