"""The conformance kit over every registered scenario and every algorithm x scenario pair,
the examples/ plugins included (the README's test command installs them)."""

import dataclasses
import os

import pytest

from fleetbench import scenarios
from fleetbench.algorithms import algorithm_config, algorithm_names
from fleetbench.bench.conformance import check_algorithm, check_scenario
from fleetbench.bench.identity import resolve
from fleetbench.common import ConfigError

SCENARIOS = scenarios.scenario_names()
ALGORITHMS = algorithm_names()


def _assert_all_pass(checks):
    failed = [c.line() for c in checks if not c.ok]
    assert not failed, "\n".join(failed)


def test_the_example_plugins_are_registered_through_their_entry_points():
    assert {"formation-n4", "formation-n7", "formation-n14"} <= set(SCENARIOS)
    assert "ippo" in ALGORITHMS


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenario_keeps_the_contract(name):
    _assert_all_pass(check_scenario(name))


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("algo", ALGORITHMS)
def test_algorithm_keeps_the_interface(algo, scenario):
    _assert_all_pass(check_algorithm(algo, scenario))


def test_the_kit_catches_a_broken_plugin():
    """A negative control: an algorithm whose resume is not exact fails the kit."""
    from fleetbench.algorithms import MAPPO, MAPPOConfig, register_algorithm

    @register_algorithm("broken-resume-mappo", MAPPOConfig)
    class Broken(MAPPO):
        def load_state_dict(self, sd):
            super().load_state_dict(sd)
            self.gen.manual_seed(12345)  # forgets the sampler's state

    checks = check_algorithm("broken-resume-mappo")
    assert not checks[0].ok and "resumed" in checks[0].detail, checks[0].line()
    assert all(c.ok for c in checks[1:])

    @register_algorithm("text-revision-mappo", MAPPOConfig)
    class TextRevision(MAPPO):
        revision = "2"  # an int, or its runs cannot be told apart from another code's

    first = check_algorithm("text-revision-mappo")[0]
    assert not first.ok and "revision" in first.detail, first.line()


def test_one_mask_setting_the_scenarios():
    spec = resolve("sea-mappo", "navigation-n4", 0, {"env.mask": "threshold"})
    assert spec.env_overrides["mask"] == "threshold"
    assert "env_mask" not in dataclasses.asdict(spec.algo_cfg)  # written once, in the scenario's config
    assert spec.to_json()["scenario_config"]["mask"] == "threshold"
    assert resolve("sea-mappo", "navigation-n4", 0, {}).env_overrides["mask"] == "paper"  # the algorithm's default
    assert resolve("mappo", "navigation-n4", 0, {}).env_overrides["mask"] == "off"
    with pytest.raises(ConfigError, match="env.mask"):
        resolve("sea-mappo", "navigation-n4", 0, {"env.mask": "off"})
    with pytest.raises(ConfigError, match="env_mask"):
        algorithm_config("sea-mappo", env_mask="paper")  # the retired second field is gone


def test_check_warns_when_reading_the_registry_imports_torch(tmp_path, monkeypatch):
    """The shipped plugin registers by name: reading the registry stays light. An interpreter in
    which torch is imported at start (a sitecustomize standing in for a plugin's entry point that
    imports it) gets the WARN with the fix, and still passes."""
    from fleetbench.bench.conformance import registry_stays_light

    light = registry_stays_light("ippo")
    assert light.ok and not light.warn, light.line()
    (tmp_path / "sitecustomize.py").write_text("import torch\n")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(tmp_path), os.environ.get("PYTHONPATH")) if p))
    heavy = registry_stays_light("ippo")
    assert heavy.ok and heavy.warn and "target=" in heavy.detail and heavy.line().startswith("WARN"), heavy.line()
