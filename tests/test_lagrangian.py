"""The Lagrangian side made fair: a multiplier whose step grows with the violation, cost advantages
in the reward's scale, a tuning objective that cannot be gamed, the audit across multipliers and
the penalty envelope's rules."""

import json

import numpy as np
import pytest
import torch
from conftest import recorded_traits

from fleetbench.algorithms import algorithm_config
from fleetbench.algorithms.lagrange import Lagrange
from fleetbench.common import ConfigError


def _replay(rule: str, cost: float, updates: int, n: int = 7, **kw) -> float:
    """lambda after ``updates`` iterations at a constant mean episode cost (fleet events per episode)."""
    lr = kw.pop("lr", 0.035 if rule == "adam" else 1.0)
    m = Lagrange(cost_limit=0.02 * n, lambda_init=0.001, lambda_lr=lr, upper=1e9, rule=rule, robots=n)
    for _ in range(updates):
        m.update(cost)
    return m.value


def test_omnisafes_rule_moves_by_its_learning_rate_whatever_the_violation():
    """The finding that made the Lagrangian side unfair: Adam normalises the gradient, so a cost of
    0.2, 2.5 or 10^6 events per episode gives the same lambda (5.60 after 160 updates)."""
    lams = [_replay("adam", c, 160) for c in (0.2, 2.5, 1e6)]
    assert max(lams) - min(lams) < 1e-3 and lams[0] == pytest.approx(5.60, abs=0.01)


def test_the_default_rules_lambda_grows_with_the_size_of_the_violation():
    """Gradient ascent on the dual: the step is the violation per robot-episode times the gain, so
    lambda is proportional to it, and at the binding scenario's violation (0.34 per robot-episode
    against 0.02) it passes 30 within 100 updates, where Adam's reached 3.5."""
    assert algorithm_config("mappo-lag").lambda_rule == "gradient"
    n = 7
    small, large = (_replay("gradient", c * n, 100) for c in (0.05, 0.34))
    assert large == pytest.approx(0.001 + 100 * (0.34 - 0.02), rel=1e-4)
    assert small == pytest.approx(0.001 + 100 * (0.05 - 0.02), rel=1e-4)
    assert large / small > 10 and large > 30 > _replay("adam", 0.34 * n, 100)
    assert _replay("gradient", 0.0, 50) == 0.0  # below the limit it falls to 0 and stays there
    assert _replay("fixed", 0.34 * n, 50) == pytest.approx(0.001)  # the envelope's probe


def test_the_multiplier_resumes_exactly():
    """Through a checkpoint's round trip (torch.save / load with weights_only, as the trainer's)."""
    import io

    for rule in ("gradient", "adam", "fixed"):
        a = Lagrange(0.14, 0.5, 0.3, 100.0, rule=rule, robots=7)
        for c in (3.0, 1.0, 0.2):
            a.update(c)
        b = Lagrange(0.14, 0.5, 0.3, 100.0, rule=rule, robots=7)
        buf = io.BytesIO()
        torch.save(a.state_dict(), buf)
        b.load_state_dict(torch.load(io.BytesIO(buf.getvalue()), weights_only=True))
        for m in (a, b):
            m.update(2.0)
        assert a.value == b.value


@pytest.mark.parametrize("key,value,needle", [
    ("lambda_rule", "sgd", "lambda_rule: must be one of gradient, adam, fixed, got 'sgd'"),
    ("lambda_gain", "-1", "lambda_gain: must be > 0, got -1.0"),
    ("lambda_lr", "0", "lambda_lr: must be > 0, got 0.0"),
    ("cost_gamma", "1.5", "cost_gamma: must be in (0, 1], got 1.5"),
    ("cost_scale", "std", "cost_scale: must be one of reward, none, got 'std'"),
    ("pid_kp", "-0.1", "pid_kp: must be >= 0, got -0.1"),
])
def test_bad_multiplier_settings_are_one_line_errors(key, value, needle):
    algo = "mappo-pidlag" if key.startswith("pid") else "mappo-lag"
    with pytest.raises(ConfigError) as e:
        algorithm_config(algo, **{key: value})
    assert str(e.value) == needle


def test_the_cost_advantage_is_in_the_reward_advantages_scale():
    """With cost_scale="reward" the policy's advantage is the advantage of r - lambda c divided by
    the reward advantages' spread, one scale for both; "none" keeps OmniSafe's centred A_c."""
    from fleetbench import scenarios
    from fleetbench.algorithms.variants import MAPPOLag

    env = scenarios.make("navigation-scarce-n4", num_envs=2, seed=0)
    raw_r = torch.tensor([[1.0, -3.0], [5.0, -1.0]])
    adv_c = torch.tensor([[0.0, 1.0], [0.0, 3.0]])
    for scale, want in (("reward", (adv_c - adv_c.mean()) / (raw_r.std() + 1e-8)), ("none", adv_c - adv_c.mean())):
        algo = MAPPOLag(algorithm_config("mappo-lag", cost_scale=scale, hidden="8"), env.spec, num_envs=2)
        assert torch.allclose(algo.cost_advantage(adv_c, raw_r), want)
    assert algorithm_config("mappo-lag").cost_gamma == 1.0  # a depletion counts 1 wherever it falls, as the limit counts it


def test_runs_made_before_the_options_existed_stay_the_runs_they_were():
    """A committed run lacks lambda_rule, cost_gamma and cost_scale: it is compared with what it
    used (the config's legacy values: OmniSafe's rule), not with today's defaults."""
    from fleetbench.bench.identity import resolve

    legacy = {"lambda_rule": "adam", "cost_gamma": "0.99", "cost_scale": "none"}
    old = resolve("mappo-lag", "navigation-scarce-n7", 0, legacy)
    meta = json.loads(json.dumps(old.to_json(), default=str))
    for k in legacy:
        del meta["algo_config"][k]
    meta["versions"] = {"environment": 2, "algorithm_revision": 1}
    assert old.same_run(meta)
    assert not resolve("mappo-lag", "navigation-scarce-n7", 0, {}).same_run(meta)  # the new default is another run


def _strategy_scores(objective: str, scenario: str = "navigation-scarce-n7"):
    from fleetbench.bench.audit import objective_audit

    return objective_audit(scenario, objective, episodes=16, seed=0)


def test_the_a2_objective_pays_for_idling_where_the_constraint_binds():
    res = _strategy_scores("a2")
    assert res.scores["doomed-stay"] > res.scores["go-to-goal"] and not res.ok


def test_the_constrained_objective_cannot_be_gamed_by_the_listed_strategies():
    res = _strategy_scores("constrained")
    assert res.ok, res.scores
    best = res.scores["go-to-goal"]
    for s in ("doomed-stay", "stand-still", "task-greedy"):
        assert res.scores[s] <= best + 1e-9, (s, res.scores)
    assert res.scores["task-greedy"] < 0  # it depletes: below every strategy that keeps the limit


def test_tune_refuses_an_objective_a_strategy_games(tmp_path):
    from fleetbench.bench.studies import tune

    with pytest.raises(ConfigError, match=r"^objective: under 'a2' on navigation-scarce-n7 the strategy doomed-stay"):
        tune(tmp_path / "study", "mappo-lag", "navigation-scarce-n7", 1, 10, {}, objective="a2")
    assert not (tmp_path / "study").exists()  # refused before anything is written


@pytest.mark.parametrize("algo", ["mappo-lag", "mappo-pidlag"])
def test_every_lagrangian_arm_keeps_the_intended_strategy_best_at_every_multiplier(algo):
    """Audited at lambda = 0, at the break-even lambda (where task-greedy stops paying) and at a
    large one: among the strategies that keep the constraint the intended one (or its declared
    variant) wins at each."""
    from fleetbench.bench.audit import lambda_audit

    rows = lambda_audit("navigation-scarce-n7", algo, lambdas=(30.0,), episodes=8, seed=0)
    assert [r["label"] for r in rows] == ["0", "break-even", "30"]
    be = rows[1]["lambda"]
    assert be > 0  # task-greedy pays at lambda 0: the constraint binds
    for r in rows:
        assert r["intended_wins"], r


def _lag_run(root, algo, seed, lam, gc, dep, rule="fixed", n=7):
    d = root / algo / "navigation-scarce-n7" / (f"seed{seed}-envelope-lambda{lam:g}" if rule == "fixed" else f"seed{seed}")
    d.mkdir(parents=True)
    cfg = {"algo": algo, "scenario": "navigation-scarce-n7", "seed": seed, "scenario_config": {"num_agents": n},
           "algo_config": {"cost_limit": 0.02, "lambda_rule": rule, "lambda_init": lam},
           "traits": recorded_traits(algo)}
    (d / "config.json").write_text(json.dumps(cfg))
    rows = []
    for k in range(1, 9):
        rows.append({"kind": "update", "update": k, "env_steps": 1000 * k, "cum_depletions": 10 * k,
                     "train_depletion_rate": dep, "train_goal_completion": gc, "lambda": lam, "train_cost": dep * n,
                     "episodes": 10})
        rows.append({"kind": "eval", "update": k, "env_steps": 1000 * k, "goal_completion": gc, "depletion_rate": dep,
                     "mean_battery": 0.5, "battery_variance": 0.01, "readiness": 0.8, "return": gc})
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (d / "DONE").write_text(json.dumps({"env_steps": 8000}))


def test_the_envelope_table_and_its_verdict_on_an_adaptive_arm(tmp_path):
    """Frozen multipliers make the envelope; an adaptive arm that sits below it (lower completion at
    no fewer depletions, decided by intervals) has a dynamics problem, one on it does not."""
    from fleetbench.analysis.envelope import envelope, envelope_table, verdict
    from fleetbench.analysis.runs import read_runs

    rng = np.random.default_rng(0)
    for lam, gc, dep in ((0.3, 0.60, 0.30), (3.0, 0.50, 0.10), (30.0, 0.10, 0.02)):
        for s in range(3):
            _lag_run(tmp_path, "mappo-lag", s, lam, gc + 0.005 * rng.standard_normal(), dep + 0.002 * rng.standard_normal())
    for s in range(3):  # adaptive: completion 0.30 at 0.10 depletions, below the lambda = 3 point
        _lag_run(tmp_path, "mappo-pidlag", s, 0.5, 0.30 + 0.005 * s, 0.10 + 0.002 * s, rule="pid")
    runs = read_runs(tmp_path)
    env = envelope(runs, "navigation-scarce-n7")
    assert [p["lambda"] for p in env] == [0.3, 3.0, 30.0] and all(p["seeds"] == 3 for p in env)
    t = envelope_table(runs, "navigation-scarce-n7")
    assert t.name == "table_envelope" and len(t.rows) == 3 and "0.600" in t.rows[0][2]
    words = verdict(runs, "navigation-scarce-n7", "mappo-pidlag")
    assert words.startswith("below the envelope") and "lambda = 3" in words
    from fleetbench.analysis.report import answer

    line = [ln for ln in answer(runs) if ln.startswith("- **The penalty envelope**")]
    assert line and "`mappo-pidlag` is below the envelope" in line[0]


def test_a_folder_of_envelope_runs_alone_regenerates_its_table(tmp_path):
    """The envelope's own folder holds no main comparison: `figures` writes its table and a
    REPORT.md that says so (it used to stop at the missing main scenario)."""
    from fleetbench.bench.cli import main

    for lam, gc, dep in ((1.0, 0.6, 0.3), (10.0, 0.4, 0.05)):
        for s in range(2):
            _lag_run(tmp_path / "runs", "mappo-lag", s, lam, gc + 0.01 * s, dep)
    assert main(["figures", "--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "fig")]) == 0
    report = (tmp_path / "fig" / "REPORT.md").read_text()
    assert "no main comparison" in report and "| mappo-lag | 10 |" in report
    assert (tmp_path / "fig" / "table_envelope.md").is_file()
