"""The conformance kit: does a scenario or an algorithm plugin keep the contracts?

``fleetbench check scenario NAME`` and ``fleetbench check algorithm NAME [--scenario S]`` run these
checks and print one line per check; plugin authors can call them from their own tests::

    from fleetbench.bench.conformance import check_algorithm, check_scenario
    assert all(c.ok for c in check_scenario("my-scenario"))

The contracts are written in ``scenarios/base.py`` and ``algorithms/base.py``. Every registered
pair is run by fleetbench's own tests (tests/test_conformance.py), the examples/ plugins included.
"""

from __future__ import annotations

import dataclasses
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from fleetbench import scenarios
from fleetbench.algorithms import algorithm_config, algorithm_entry
from fleetbench.common import ConfigError
from fleetbench.common.rundir import RunDir

from .trainer import TIMING_KEYS

__all__ = ["Check", "check_scenario", "check_algorithm", "registry_stays_light", "TINY_TRAINING"]


@dataclass
class Check:
    name: str
    ok: bool
    detail: str = ""
    warn: bool = False  # passes, with something the plugin's author should fix (said as WARN)

    def line(self) -> str:
        tag = "FAIL" if not self.ok else "WARN" if self.warn else "PASS"
        return f"{tag}  {self.name}" + (f": {self.detail}" if self.detail else "")


def registry_stays_light(name: str) -> Check:
    """Reading the registry (what ``fleetbench list`` and ``--help`` do) and building the plugin's
    config, in a fresh interpreter: a plugin whose entry point imports torch makes every command
    start seconds slower (docs/plugins.md: register the class by name, ``target=``)."""
    import subprocess
    import sys

    code = ("import sys, time; t = time.perf_counter(); from fleetbench.algorithms import algorithm_config, "
            f"algorithm_names; algorithm_names(); algorithm_config({name!r}); "
            "print('torch' in sys.modules, round(time.perf_counter() - t, 2))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    if p.returncode != 0:
        return Check("registry read without torch", False, (p.stderr.strip().splitlines() or ["failed"])[-1])
    heavy, secs = p.stdout.split()
    if heavy == "True":
        return Check("registry read without torch", True, f"reading the registry and {name}'s config imports torch "
                     f"({secs} s): every `fleetbench list` and `--help` pays it; register the class by name "
                     "(register_algorithm(name, Config, target='module:Class'), docs/plugins.md)", warn=True)
    return Check("registry read without torch", True, f"{secs} s")


def _run(name: str, fn: Callable[[], str | None]) -> Check:
    try:
        return Check(name, True, fn() or "")
    except AssertionError as exc:
        return Check(name, False, str(exc) or "assertion failed")
    except Exception as exc:  # noqa: BLE001 - a crash is a failed check, reported in one line
        return Check(name, False, f"{type(exc).__name__}: {exc}")


def _one_line_error(fn: Callable[[], object], needle: str) -> str:
    try:
        fn()
    except ConfigError as exc:
        msg = str(exc)
        assert "\n" not in msg and needle in msg, f"error is not one line naming {needle!r}: {msg!r}"
        return msg
    raise AssertionError(f"no ConfigError for a bad {needle!r}")


def _random_valid(rng: np.random.Generator, mask: np.ndarray) -> np.ndarray:
    u = rng.random(mask.shape) * mask
    return np.argmax(u + mask * 1e-12, axis=-1)


def _equal_results(a, b, where: str) -> None:
    for f in ("obs", "state", "action_mask", "cost", "terminated", "truncated"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f"{where}: {f} differs"
    for k in a.reward_terms:
        assert np.array_equal(a.reward_terms[k], b.reward_terms[k]), f"{where}: reward term {k} differs"


# --- scenarios --------------------------------------------------------------------------------

def check_scenario(name: str, steps: int = 12, **overrides) -> list[Check]:
    """The scenario contract (scenarios/base.py): spec against what reset/step return, the episode
    info, the mask, batched = separate runs, exact resume from get_state, one-line config errors."""
    checks = []
    env = scenarios.make(name, num_envs=3, seed=5, **overrides)
    spec = env.spec
    e, n = env.num_envs, env.num_agents

    def spec_matches() -> str:
        assert spec.num_agents == n and spec.num_actions >= 1, "spec.num_agents / num_actions"
        rng = np.random.default_rng(0)
        r = env.reset()
        for t in range(spec.horizon + 1):
            assert r.obs.shape == (e, n, spec.obs_dim) and r.obs.dtype == np.float32, f"obs {r.obs.shape} {r.obs.dtype}"
            assert r.state.shape == (e, n, spec.state_dim) and r.state.dtype == np.float32, f"state {r.state.shape}"
            assert r.action_mask.shape == (e, n, spec.num_actions) and r.action_mask.dtype == bool, "action_mask"
            assert r.action_mask[..., 0].all(), "action 0 must always be allowed"
            assert set(r.reward_terms) == set(spec.reward_terms), f"reward terms {sorted(r.reward_terms)}"
            assert all(v.shape == (e, n) for v in r.reward_terms.values()), "reward terms must be [E, N]"
            assert r.cost.shape == (e, n), "cost must be [E, N]"
            assert r.terminated.shape == r.truncated.shape == (e,), "terminated / truncated must be [E]"
            r = env.step(_random_valid(rng, r.action_mask))
            assert {"done", "collisions"} <= set(r.info), f"info keys {sorted(r.info)}"
            assert np.array_equal(r.info["done"], r.terminated | r.truncated), "info['done'] = terminated | truncated"
            if r.info["done"].any():
                ep = r.info["episode"]
                missing = (set(spec.episode_metrics) | {"cost", "length", "done"}) - set(ep)
                assert not missing, f"info['episode'] lacks {sorted(missing)}"
                assert set(spec.headline_metrics) <= set(spec.episode_metrics), "headline metrics are episode metrics"
                assert r.info["final_obs"].shape == r.obs.shape and r.info["final_state"].shape == r.state.shape
                return f"{t + 1} steps to the first episode end"
        raise AssertionError(f"no episode ended within horizon + 1 = {spec.horizon + 1} steps")

    def batched_equals_separate() -> None:
        seeds = [11, 12, 13]
        batched = scenarios.make(name, num_envs=3, seed=seeds, **overrides)
        single = [scenarios.make(name, num_envs=1, seed=[s], **overrides) for s in seeds]
        rb, rs = batched.reset(), [s.reset() for s in single]
        rng = np.random.default_rng(1)
        for t in range(steps):
            a = _random_valid(rng, rb.action_mask)
            rb = batched.step(a)
            rs = [s.step(a[k:k + 1]) for k, s in enumerate(single)]
            for k in range(3):
                assert np.array_equal(rb.obs[k:k + 1], rs[k].obs), f"step {t}: env {k} obs differs from its separate run"
                assert np.array_equal(rb.action_mask[k:k + 1], rs[k].action_mask), f"step {t}: env {k} mask differs"

    def exact_resume() -> None:
        a_env = scenarios.make(name, num_envs=2, seed=7, **overrides)
        rng = np.random.default_rng(2)
        r = a_env.reset()
        for _ in range(steps // 2):
            r = a_env.step(_random_valid(rng, r.action_mask))
        b_env = scenarios.make(name, num_envs=2, seed=99, **overrides)
        b_env.set_state(a_env.get_state())
        _equal_results(a_env.current(), b_env.current(), "current() after set_state")
        for t in range(steps):
            act = _random_valid(rng, r.action_mask)
            r, r2 = a_env.step(act), b_env.step(act)
            _equal_results(r, r2, f"step {t} after set_state")

    def bad_input() -> str:
        msg = _one_line_error(lambda: scenarios.make(name, not_a_field=1, **overrides), "not_a_field")
        env1 = scenarios.make(name, num_envs=1, seed=0, **overrides)
        env1.reset()
        _one_line_error(lambda: env1.step(np.zeros((1, n + 1), dtype=np.int64)), "actions")
        return msg

    def reward_audit() -> str:
        return _audit_line(name, None, overrides)

    checks.append(_run("spec matches reset/step, info keys and episode metrics", spec_matches))
    checks.append(_run("batched environments equal separate runs", batched_equals_separate))
    checks.append(_run("get_state/set_state resumes exactly", exact_resume))
    checks.append(_run("bad overrides and actions get one-line errors", bad_input))
    checks.append(_run("reward audit: no scripted strategy beats the intended one (scripted_policy) under any "
                       "registered algorithm's accounting", reward_audit))
    return checks


#: Layouts per strategy in the kit's reward audit (``fleetbench audit`` takes more).
AUDIT_EPISODES = 6


def _audit_line(scenario: str, algos: list[str] | None, overrides: dict) -> str:
    from .audit import audit

    res = audit(scenario, algos, episodes=AUDIT_EPISODES, seed=0, overrides={f"env.{k}": v for k, v in overrides.items()})
    losers = {a: res.winners[a] or ["(the intended strategy broke the constraint)"]
              for a in res.algorithms if not res.intended_wins(a)}
    assert not losers, "strategies beat the intended one: " + "; ".join(f"{a}: {', '.join(w)}" for a, w in losers.items())

    def rivals(a):  # where the constraint binds, only the strategies that kept it compete
        return [s for s in res.strategies if s not in res.intended and s not in res.winners[a]
                and (not res.constraint_binds or res.feasible[(a, s)])]
    margin = min((max(res.returns[(a, s)] for s in res.intended if s in res.winners[a])
                  - max(res.returns[(a, s)] for s in rivals(a))
                  for a in res.algorithms if rivals(a)), default=float("inf"))
    line = f"{len(res.algorithms)} algorithms x {len(res.strategies)} strategies, smallest margin {margin:.2f}"
    if res.constraint_binds and algos is None:  # the scenario's claim: without its constraint, greed pays
        binds = [a for a in res.algorithms if res.binds(a) and not res.feasible[(a, "task-greedy")]]
        assert binds, "the scenario declares constraint_binds, but task-greedy earns no more than the intended " \
                      "strategy under any algorithm (or never breaks the constraint)"
        line += f"; the constraint binds under {', '.join(binds)}"
    return line


# --- algorithms -------------------------------------------------------------------------------

#: The smallest training that exercises everything (two updates of two envs).
TINY_TRAINING = {"num_envs": "2", "rollout_steps": "10", "chunk_length": "5", "hidden": "16", "ppo_epochs": "2",
                 "num_minibatches": "2", "train.eval_envs": "2", "train.eval_every": "0.5", "train.eval_min_steps": "0",
                 "train.checkpoint_every": "1", "train.torch_threads": "1", "precision": "fp32"}


def _tiny(algo: str, scenario: str, extra: dict) -> dict:
    _, cfg_cls = __import__("fleetbench.algorithms", fromlist=["x"]).algorithm_entry(algo)
    fields = {f for f in cfg_cls.__dataclass_fields__}
    over = {k: v for k, v in TINY_TRAINING.items() if k.startswith("train.") or k in fields}
    return {**over, **extra}


def _rows(run: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in RunDir(run).read_log()]


def check_algorithm(name: str, scenario: str = "navigation-n4", **extra) -> list[Check]:
    """The algorithm interface (algorithms/base.py) on ``scenario``: trains, resumes exactly, the
    update's first log-probs equal the rollout's, actions respect the mask, greedy policies act,
    one-line config errors."""
    from .trainer import build, train
    from .identity import resolve

    checks = []
    over = _tiny(name, scenario, extra)
    quiet = lambda s: None  # noqa: E731

    def trains_and_resumes() -> str:
        with tempfile.TemporaryDirectory() as d:
            spec = resolve(name, scenario, 0, over)
            steps = 2 * spec.algo_cfg.num_envs * int(getattr(spec.algo_cfg, "rollout_steps", 1))
            summary = train(spec, steps, Path(d) / "a", progress=False, echo=quiet)
            rows = _rows(Path(d) / "a")
            upd = [r for r in rows if r["kind"] == "update"]
            assert len(upd) == 2 and summary["update"] == 2, f"{len(upd)} update rows"
            assert any(r["kind"] == "eval" for r in rows) and RunDir(Path(d) / "a").done() is not None, "eval row / DONE"
            bad = [k for r in upd for k, v in r.items() if isinstance(v, float) and not np.isfinite(v)]
            assert not bad, f"non-finite logged values: {sorted(set(bad))}"
            lp = [r["first_minibatch_max_logp_diff"] for r in upd if r.get("first_minibatch_max_logp_diff") is not None]
            tol = 1e-2 if getattr(spec.algo_cfg, "precision", "fp32") == "bf16" else 0.0
            assert all(x <= tol for x in lp), f"first-minibatch log-probs differ from the rollout's by {max(lp)}"
            train(spec, steps, Path(d) / "b", progress=False, echo=quiet, stop_after=1)
            train(spec, steps, Path(d) / "b", progress=False, echo=quiet)
            assert _rows(Path(d) / "b") == rows, "a resumed run's metrics differ from an uninterrupted run's"
            rev = algorithm_entry(name)[0].revision  # what tells its runs from another code's (docs/algorithms.md)
            assert isinstance(rev, int) and not isinstance(rev, bool) and rev >= 0, f"revision: an int >= 0, got {rev!r}"
            assert RunDir(Path(d) / "a").read_config()["versions"]["algorithm_revision"] == rev, "the run's recorded revision"
            return (f"log-prob check on {len(lp)} updates" if lp else "no log-prob statistic reported") + f"; revision {rev}"

    def masks_respected() -> str:
        spec = resolve(name, scenario, 0, over)
        env, algo = build(spec, "cpu")
        r = env.reset()
        algo.begin(r)
        uses = spec.algo_cfg.traits().uses_mask
        policy = algo.policy(env.num_envs)
        rp = r
        for t in range(3):
            a = algo.act(r)
            assert a.shape == (env.num_envs, env.num_agents) and np.issubdtype(a.dtype, np.integer), "act() -> [E, N] ints"
            if uses:
                assert r.action_mask[np.arange(env.num_envs)[:, None], np.arange(env.num_agents)[None], a].all(), \
                    "act() chose a masked action"
            r = env.step(a)
            algo.observe(r)
            g = policy(rp)
            assert g.shape == a.shape, "policy() -> [E, N]"
            if uses:
                assert rp.action_mask[np.arange(env.num_envs)[:, None], np.arange(env.num_agents)[None], g].all(), \
                    "policy() chose a masked action"
            rp = env.step(g)
        return "uses the mask" if uses else "does not use the mask"

    def traits_and_mask_rule() -> str:
        """The arm declares what it is (algorithms/base.py, Traits), the run records it, and the mask
        rule holds: an arm that applies the scenario's mask refuses env.mask=off in one line."""
        from fleetbench.algorithms.base import CONSTRAINT_HANDLING, Traits

        cfg = algorithm_config(name, **{k: v for k, v in over.items() if not k.startswith(("env.", "train."))})
        t = cfg.traits()
        assert isinstance(t, Traits) and t.constraint in CONSTRAINT_HANDLING, f"traits(): a Traits, got {t!r}"
        assert t.uses_cost == bool(getattr(build(resolve(name, scenario, 0, over), "cpu")[1], "uses_cost", False)), \
            "traits().uses_cost disagrees with the algorithm's uses_cost"
        scen_fields = dataclasses.fields(scenarios.scenario_config(scenario))
        if t.uses_mask and any(f.name == "mask" for f in scen_fields):
            _one_line_error(lambda: resolve(name, scenario, 0, {**over, "env.mask": "off"}), "env.mask")
        return f"constraint handling {t.constraint!r}, uses mask {t.uses_mask}, uses cost {t.uses_cost}"

    def bad_input() -> None:
        _one_line_error(lambda: algorithm_config(name, not_a_field=1), "not_a_field")
        _one_line_error(lambda: resolve(name, scenario, 0, {"env.not_a_field": "1"}), "not_a_field")

    def reward_audit() -> str:
        return _audit_line(scenario, [name], {k[4:]: v for k, v in extra.items() if k.startswith("env.")})

    checks.append(_run("trains two updates, finite stats, first-minibatch log-probs equal the rollout's; "
                       "a run paused after one update and resumed equals it", trains_and_resumes))
    checks.append(_run("act/observe/policy shapes and the action mask", masks_respected))
    checks.append(_run("declares its traits; an arm that applies the mask refuses env.mask=off", traits_and_mask_rule))
    checks.append(_run("bad overrides get one-line errors", bad_input))
    checks.append(_run(f"reward audit on {scenario}: no scripted strategy beats the intended one under this "
                       "algorithm's accounting", reward_audit))
    return checks
