"""Energy: the physical model's published facts, the predictor, battery calibration, the masks."""

import numpy as np
import pytest

from fleetbench import scenarios
from fleetbench.scenarios import ConfigError
from fleetbench.scenarios.energy import (TRIALS, TelemetryError, evaluate, features_from_telemetry, generate_telemetry,
                              load_numpy_predictor, load_predictor, load_telemetry, write_telemetry)
from fleetbench.scenarios.energy.predictor import NumpyPredictor, TrainConfig, train_predictor
from fleetbench.scenarios.policies import GoToGoal, random_actions


def test_predictor_has_exactly_7041_parameters():
    model = load_predictor()
    assert sum(p.numel() for p in model.parameters()) == 7041
    shapes = [tuple(p.shape) for p in model.parameters()]
    assert shapes == [(64, 11), (64,), (64, 64), (64,), (32, 64), (32,), (1, 32), (1,)]


def test_generator_reproduces_the_published_power_statistics():
    d = generate_telemetry(seed=3)
    assert len(d["t"]) == 48_000
    driving = np.abs(d["v"]) > 0.05
    mean_w = d["power_mW"][driving].mean() / 1e3
    assert 3.2 <= mean_w <= 3.8, mean_w  # "typical total power about 3.5 W while driving"
    rhos = {}
    for trial in TRIALS:
        per_robot = []
        for rid in np.unique(d["robot_id"]):
            p = d["power_mW"][(d["trial"] == trial) & (d["robot_id"] == rid)]
            p = p - p.mean()
            per_robot.append(np.sum(p[1:] * p[:-1]) / np.sum(p * p))
        rhos[trial] = np.mean(per_robot)
    assert all(0.88 <= r <= 0.99 for r in rhos.values()), rhos
    assert 0.93 <= np.mean(list(rhos.values())) <= 0.97, rhos  # "lag-1 autocorrelation 0.95"
    assert np.all(np.mod(d["power_mW"], 10) == 0)  # INA260 10 mW resolution


def test_shipped_weights_meet_the_paper_targets_on_fresh_data():
    pred = load_numpy_predictor()
    held = generate_telemetry(robots=8, trials=("random_walk",), seed=777)
    zero = generate_telemetry(robots=7, seed=888, robot_id_offset=100)  # parameters never seen
    r_held, r_zero = evaluate(pred, held), evaluate(pred, zero)
    assert r_held["teacher_forced"]["r2"] >= 0.88, r_held
    assert r_zero["teacher_forced"]["r2"] >= 0.85, r_zero
    for r in (r_held, r_zero):
        assert r["autoregressive"]["r2"] < r["teacher_forced"]["r2"]  # both modes reported, AR harder


def test_numpy_predictor_matches_torch_module():
    import torch

    model = load_predictor()
    pred = load_numpy_predictor()
    x, _ = features_from_telemetry(generate_telemetry(robots=2, samples_per_trial=100, seed=5))
    with torch.no_grad():
        ref = model(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(pred(x), np.clip(ref, 0, None), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(pred.fast(x.astype(np.float32)), pred(x), rtol=1e-4, atol=0.5)


def test_compiled_rollout_matches_the_numpy_reference():
    """The simulator's one-call predictor rollout against ``fast`` per iteration (float32 rounding)."""
    pred = load_numpy_predictor()
    rng = np.random.default_rng(4)
    m, s = 37, 30
    feat0 = np.zeros((m, 11), np.float32)
    feat0[:, :2] = rng.uniform(-0.2, 0.2, (m, 2))
    feat0[:, 6:] = rng.uniform(1500, 6000, (m, 5))
    v, w = rng.uniform(-0.2, 0.2, (s, m)), rng.uniform(-3.0, 3.0, (s, m))
    k = rng.uniform(1e-7, 2e-7, m)
    out = {}
    for method in ("kernel", "blas", "numpy"):
        feat, level, use = feat0.copy(), np.ones(m), np.zeros(m)
        pred.rollout(feat, v, w, k, level, use, np.full(m, 1500.0), method=method)
        out[method] = feat, level, use
    np.testing.assert_allclose(out["kernel"][0], out["numpy"][0], rtol=1e-5, atol=0.05)  # mW lags, features
    np.testing.assert_allclose(out["kernel"][2], out["numpy"][2], rtol=1e-5)
    np.testing.assert_allclose(out["blas"][0], out["numpy"][0], rtol=1e-5, atol=0.05)
    np.testing.assert_allclose(out["kernel"][1] + out["kernel"][2], 1.0, rtol=1e-12)  # use is what left level
    assert np.all(out["kernel"][2] > 0)


@pytest.mark.parametrize("m", [1, 7, 112, 113, 1000])
def test_compiled_predictor_is_row_invariant(m):
    """A row's power does not depend on how many other rows share the call, nor on where it sits:
    the promise behind "batched environments equal separate runs" (docs/scenarios.md, "What is
    bitwise"). BLAS cannot make it (its blocking depends on the shape and the CPU), so the compiled
    kernels sum in a fixed order. Rows are checked inside an oddly sized larger block at an odd
    offset, and alone."""
    pred = load_numpy_predictor()
    rng = np.random.default_rng(m)
    big = 1000 + 37
    feat0 = np.zeros((big, 11), np.float32)
    feat0[:, :2] = rng.uniform(-0.2, 0.2, (big, 2))
    feat0[:, 2:6] = rng.uniform(-0.2, 0.2, (big, 4))
    feat0[:, 6:] = rng.uniform(1000, 8000, (big, 5))
    s = 30
    v, w = rng.uniform(-0.2, 0.2, (s, big)), rng.uniform(-3.0, 3.0, (s, big))
    k, off = rng.uniform(1e-7, 2e-7, big), np.full(big, 1500.0)
    at = 13  # the rows [at, at + m) of the big block
    rows = slice(at, at + m)

    def roll(sel):
        feat, level, use = feat0[sel].copy(), np.ones(len(k[sel])), np.zeros(len(k[sel]))
        pred.rollout(feat, np.ascontiguousarray(v[:, sel]), np.ascontiguousarray(w[:, sel]), k[sel], level, use,
                     off[sel], method="auto")
        return feat, level, use

    whole, part = roll(slice(None)), roll(rows)
    for a, b in zip(whole, part):
        np.testing.assert_array_equal(a[rows], b)
    alone = [roll(slice(i, i + 1)) for i in (at, at + m - 1)]  # first and last row, one at a time
    for (a_feat, a_level, a_use), i in zip(alone, (0, m - 1)):
        np.testing.assert_array_equal(a_feat[0], part[0][i])
        np.testing.assert_array_equal(a_use[0], part[2][i])
    one_pass_whole = pred.fast(feat0).copy()
    np.testing.assert_array_equal(pred.fast(np.ascontiguousarray(feat0[rows])), one_pass_whole[rows])


def test_scenario_energy_paths_agree():
    """``energy_method="numpy"`` (reference) and the compiled default drain the same batteries."""
    levels = {}
    for method in ("auto", "numpy"):
        env = scenarios.make("navigation-n7", num_envs=4, seed=6, energy_method=method)
        rng = np.random.default_rng(0)
        r = env.reset()
        for _ in range(40):
            r = env.step(random_actions(rng, r.action_mask))
        levels[method] = env.battery.copy()
    assert levels["auto"].max() < 0.9  # the batteries did drain
    np.testing.assert_allclose(levels["auto"], levels["numpy"], atol=1e-5)


def test_retraining_on_a_small_set_is_reproducible_and_shipped_weights_still_load(tmp_path):
    data = generate_telemetry(robots=2, samples_per_trial=300, seed=11)
    path = tmp_path / "t.csv"
    write_telemetry(data, path)
    loaded = load_telemetry(path)
    x, y = features_from_telemetry(loaded)
    m1 = NumpyPredictor.from_torch(train_predictor(x, y, TrainConfig(seed=1, epochs=3)))
    m2 = NumpyPredictor.from_torch(train_predictor(x, y, TrainConfig(seed=1, epochs=3)))
    m3 = NumpyPredictor.from_torch(train_predictor(x, y, TrainConfig(seed=2, epochs=3)))
    np.testing.assert_array_equal(m1(x[:50]), m2(x[:50]))
    assert not np.array_equal(m1(x[:50]), m3(x[:50]))
    assert evaluate(m1, loaded)["teacher_forced"]["r2"] > 0.5  # it learned something in 3 epochs
    shipped = load_numpy_predictor()
    assert np.all(np.isfinite(shipped(x))) and 1000 < shipped(x).mean() < 5000


@pytest.mark.parametrize("mutate,needle", [
    (lambda rows: [r[:3] + r[4:] for r in rows], "missing column"),
    (lambda rows: [rows[0]] + [r[:3] + [str(float(r[3]) / 1000)] + r[4:] for r in rows[1:]], "watts"),
    (lambda rows: [rows[0], rows[1][:1] + ["nan"] + rows[1][2:]] + rows[2:], "NaN"),
    (lambda rows: [rows[0], rows[2], rows[1]] + rows[3:], "not strictly increasing"),
    (lambda rows: [rows[0]] + [r[:1] + [str(float(r[1]) * 1000)] + r[2:] for r in rows[1:]], "m/s"),
    (lambda rows: rows[:5], "needs at least 6"),  # a run shorter than the predictor's lag window + 1
    (lambda rows: [rows[0], rows[1][:4] + ["1e300"] + rows[1][5:]] + rows[2:], "robot_id: row 2 is not an integer"),
    (lambda rows: [rows[0], rows[1][:4] + ["1.5"] + rows[1][5:]] + rows[2:], "robot_id: row 2 is not an integer"),
])
def test_bad_telemetry_gets_one_line_errors(tmp_path, mutate, needle):
    import csv

    path = tmp_path / "t.csv"
    write_telemetry(generate_telemetry(robots=1, samples_per_trial=20, trials=("straight",), seed=0), path)
    rows = list(csv.reader(open(path)))
    bad = tmp_path / "bad.csv"
    with open(bad, "w", newline="") as f:
        csv.writer(f).writerows(mutate(rows))
    with pytest.raises(TelemetryError) as exc:
        load_telemetry(bad)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def _run(mask: str, policy: str, episodes: int, seed: int, n: int = 7, envs: int = 16, **overrides):
    env = scenarios.make(f"navigation-n{n}", num_envs=envs, seed=seed, mask=mask, **overrides)
    rng = np.random.default_rng(seed)
    gtg = GoToGoal(seed)
    r = env.reset()
    eps, events, all_masked = [], 0, 0
    while len(eps) < episodes:
        a = random_actions(rng, r.action_mask) if policy == "random" else gtg(env, r.action_mask)
        r = env.step(a)
        events += int(r.info["depletion_events"].sum())
        all_masked += int((~r.action_mask.any(axis=-1)).sum())
        assert r.action_mask[..., 0].all()
        if "episode" in r.info:
            ep = r.info["episode"]
            eps += [{k: v[e] for k, v in ep.items()} for e in np.flatnonzero(ep["done"])]
    return eps, events, all_masked


# --- calibration targets (docs/energy.md 4), measured with `fleetbench energy calibrate` ---------------

@pytest.fixture(scope="module")
def calibration():
    """Rows at the calibrated capacity and 5% either side, N = 7, mask off, 96 episodes each (as calibrated)."""
    from fleetbench.bench.energy_cmd import calibrate_row

    cap = scenarios.scenario_config("navigation-n7").capacity
    return {f: calibrate_row("navigation-n7", cap * f, 96, seed=3) for f in (1 / 1.05, 1.0, 1.05)}


def test_calibration_random_policy_depletes_early_and_substantially(calibration):
    row = calibration[1.0]
    assert row["random_depletion_rate"] >= 0.3, row
    assert row["random_early_share"] >= 0.5, row  # depletion is not a clock: most happen before step 90


def test_calibration_go_to_goal_ends_near_the_papers_batteries_with_spread(calibration):
    row = calibration[1.0]
    assert row["go_to_goal_depletion_events"] == 0, row
    assert row["go_to_goal_goal_completion"] >= 0.98, row
    assert 0.72 <= row["go_to_goal_mean_battery"] <= 0.85, row
    assert row["go_to_goal_battery_variance"] >= 0.01, row  # robots with far goals use more


def test_calibration_is_not_a_knife_edge(calibration):
    rates = [calibration[f]["random_depletion_rate"] for f in (1 / 1.05, 1.0, 1.05)]
    assert rates[0] >= rates[1] >= rates[2]
    assert rates[0] - rates[1] <= 0.2 and rates[1] - rates[2] <= 0.2, rates


def test_energy_and_balance_terms_at_the_papers_scale(calibration):
    """With beta = 0.4 the energy term is 20-70% of the task term over go-to-goal (paper: about 40%)."""
    row = calibration[1.0]
    assert 0.2 <= row["energy_to_task"] <= 0.7, row
    assert row["balance_to_task"] >= 0.01, row


def test_a_settled_robot_barely_drains_under_the_motion_drain():
    from fleetbench.bench.energy_cmd import settled_drain

    cfg = scenarios.scenario_config("navigation-n7")
    assert settled_drain("navigation-n7") < (cfg.b_mask - cfg.b_crit) / 2
    # the total draw is a clock: the same robot drains about as much as the whole margin
    assert settled_drain("navigation-n7", battery_drain="total") > (cfg.b_mask - cfg.b_crit) / 2


def test_masks_off_threshold_paper_invariant():
    """A random policy that samples only allowed actions: the paper's mask removes >= 90% of the
    mask-off depletions; the invariant mask all but those a teammate's barrier push causes
    (docs/energy.md 6)."""
    from fleetbench.bench.energy_cmd import mask_table

    rows = mask_table("navigation-n7", 48, seed=1)
    assert rows["off"] > 200
    assert rows["threshold"] < rows["off"]
    assert rows["paper"] <= 0.1 * rows["off"], rows
    assert rows["invariant"] <= 0.02 * rows["off"], rows


def test_random_policy_never_gets_an_all_masked_row():
    for mode in ("paper", "invariant"):
        *_, all_masked = _run(mode, "random", 16, seed=1)
        assert all_masked == 0


def test_total_drain_keeps_the_time_driven_battery():
    """``battery_drain="total"`` is the earlier model (122 J, every watt drains): go-to-goal ends near 0.74."""
    cfg = scenarios.scenario_config("navigation-n7", battery_drain="total")
    assert cfg.capacity == 122.0
    eps, events, _ = _run("off", "gtg", 16, seed=3, battery_drain="total")
    assert events == 0
    assert 0.70 <= np.mean([e["mean_battery"] for e in eps]) <= 0.80


def test_threshold_mask_blocks_moves_below_b_mask():
    env = scenarios.make("navigation-n4", num_envs=2, seed=0, mask="threshold")
    env.reset()
    env.battery[0, 0] = 0.152
    mask = env.action_mask()
    assert mask[0, 0].tolist() == [True, False, False, False, False]
    assert mask[1].all() and mask[0, 1:].all()


def test_depletion_makes_a_robot_lost_and_costs_one():
    env = scenarios.make("navigation-n4", num_envs=1, seed=0)
    env.reset()
    env.battery[0, 2] = 0.1501
    r = env.step(np.array([[4, 4, 4, 4]]))
    assert r.cost[0].tolist() == [0.0, 0.0, 1.0, 0.0]
    assert r.reward_terms["deplete"][0, 2] == -1.0 and r.info["depletion_events"][0] == 1
    assert env.lost[0, 2]
    assert not r.action_mask[0, 2, 1:].any()  # a spent robot only gets null
    pose = env.poses[0, 2].copy()
    r = env.step(np.array([[0, 1, 1, 1]]))
    assert r.cost[0, 2] == 0.0  # the event is counted once
    np.testing.assert_array_equal(env.poses[0, 2], pose)  # and it stops where it is, held in the barrier


def test_reward_terms_come_from_the_battery():
    env = scenarios.make("navigation-n7", num_envs=2, seed=0)
    env.reset()
    b0 = env.battery.copy()
    r = env.step(np.ones((2, 7), int))
    # normalised terms: energy in full-speed steps, balance in units of a uniform spread's variance
    np.testing.assert_allclose(-r.reward_terms["energy"] * env._energy_unit, b0 - env.battery, atol=1e-12)
    assert (r.reward_terms["energy"] < 0).all() and (r.reward_terms["energy"] > -1.5).all()
    np.testing.assert_allclose(r.reward_terms["balance"][:, 0] * env._balance_unit, -env.battery.var(axis=1))
    raw = scenarios.make("navigation-n7", num_envs=2, seed=0, term_units="raw")
    raw.reset()
    r2 = raw.step(np.ones((2, 7), int))
    np.testing.assert_allclose(-r2.reward_terms["energy"], b0 - raw.battery, atol=1e-12)
    assert (r.reward_terms["safety"] == 1).all() and (r.reward_terms["ready"] == 1).all()
    np.testing.assert_allclose(r.obs[..., 5], env.battery, atol=1e-6)
    np.testing.assert_allclose(r.obs[:, 0, 6:], env.battery, atol=1e-6)


def test_heterogeneous_batteries_are_a_config_away():
    env = scenarios.make("navigation-n7", num_envs=3, seed=0, initial_battery_spread=0.3, capacity_spread=0.2)
    env.reset()
    assert env.battery.min() >= 0.7 and env.battery.max() <= 1.0 and env.battery.std() > 0.01
    assert env._battery.capacity.std() > 0


def test_measured_mode_reports_predictor_r2():
    env = scenarios.make("navigation-n4", num_envs=2, seed=0, battery="measured", mask="paper")
    r = env.reset()
    pol = GoToGoal(0)
    for _ in range(15):
        r = env.step(pol(env, r.action_mask))
    assert 0.5 < env._battery.predictor_r2() <= 1.0
    assert (env.battery < 1.0).all()


@pytest.mark.parametrize("overrides,field", [
    ({"b_mask": 0.1}, "b_mask"), ({"mask": "magic"}, "mask"), ({"capacity_J": -1.0}, "capacity_J"),
    ({"battery": "off", "mask": "paper"}, "mask"), ({"battery": "solar"}, "battery"),
    ({"capacity_J": 0.0}, "capacity_J"), ({"battery_drain": "clock"}, "battery_drain"), ({"term_units": "J"}, "term_units"),
])
def test_bad_energy_config(overrides, field):
    with pytest.raises(ConfigError) as exc:
        scenarios.make("navigation-n7", **overrides)
    assert field in str(exc.value)


def test_missing_or_corrupt_predictor_weights(tmp_path):
    bad = tmp_path / "w.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="predictor"):
        scenarios.make("navigation-n7", predictor_weights=str(bad))
    with pytest.raises(ConfigError, match="predictor"):
        scenarios.make("navigation-n7", predictor_weights=str(tmp_path / "none.npz"))


def test_compiled_clf_rollout_matches_the_fleets_controller():
    """The masks' kinematic CLF rollout (one compiled call) against the fleet's clf/clip/integrate."""
    from fleetbench.scenarios.energy.battery import clf_commands
    from fleetbench.scenarios.fleet import ROBOTARIUM, FleetSim

    fleet = FleetSim(ROBOTARIUM)
    rng = np.random.default_rng(2)
    pose = np.column_stack([rng.uniform(-1.4, 1.4, 50), rng.uniform(-0.8, 0.8, 50), rng.uniform(-np.pi, np.pi, 50)])
    wp = pose[:, :2] + 0.2 * rng.choice([-1.0, 1.0], (50, 2)) * (rng.random((50, 2)) < 0.5)
    for every in (1, 15):
        kv, kw = clf_commands(fleet, pose, wp, 30, every, "kernel")
        nv, nw = clf_commands(fleet, pose, wp, 30, every, "numpy")
        np.testing.assert_allclose(kv, nv, atol=1e-12)
        np.testing.assert_allclose(kw, nw, atol=1e-12)
    assert np.abs(kw).max() > 0.5 and np.abs(kv).max() > 0.1  # turning and driving both happen
