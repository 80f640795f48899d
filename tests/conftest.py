import numpy as np
import pytest


@pytest.fixture(autouse=True)
def _registries_as_shipped():
    """A test's own plugins (a negative control's broken arm) leave the registries with the test,
    so a later test that reads every registered arm sees the shipped ones and the installed
    plugins only, whatever order the suite runs in."""
    from fleetbench.algorithms.registry import _ALGORITHMS, algorithm_names
    from fleetbench.scenarios.registry import _SCENARIOS, scenario_names

    algorithm_names(), scenario_names()  # the installed plugins join before the snapshot
    saved = [(reg, dict(reg.entries)) for reg in (_ALGORITHMS, _SCENARIOS)]
    yield
    for reg, entries in saved:
        reg.entries.clear()
        reg.entries.update(entries)


def recorded_traits(algo: str, tag: str = "") -> dict:
    """The traits the trainer records in a run of ``algo`` (variant ``tag``), for synthetic runs."""
    from fleetbench.algorithms import algorithm_config

    return algorithm_config(algo, **({"use_mask": "true"} if tag == "mask-only" else {})).traits().to_json()


def safe_instances(rng: np.random.Generator, count: int, n: int, r: float = 0.17, arena=(-1.6, 1.6, -1.0, 1.0)):
    """Random *feasible* barrier-QP states: projected positions with every pair at least r apart
    and inside the wall inset, many of them tight (pairs within 5% of r, robots on the wall inset)."""
    lo = np.array([arena[0] + r / 2, arena[2] + r / 2])
    hi = np.array([arena[1] - r / 2, arena[3] - r / 2])
    out = np.zeros((count, n, 2))
    for b in range(count):
        pts: list[np.ndarray] = []
        while len(pts) < n:
            u = rng.random()
            if pts and u < 0.45:  # touching an existing robot
                base = pts[rng.integers(len(pts))]
                ang = rng.uniform(0, 2 * np.pi)
                p = base + r * (1 + rng.uniform(0, 0.05) ** 2) * np.array([np.cos(ang), np.sin(ang)])
            elif u < 0.7:  # on (or a hair inside) a wall inset
                p = rng.uniform(lo, hi)
                k = rng.integers(2)
                p[k] = (lo if rng.random() < 0.5 else hi)[k]
                p[k] += -np.sign(p[k]) * rng.uniform(0, 1e-3) ** 2
            else:
                p = rng.uniform(lo, hi)
            if np.all(p >= lo) and np.all(p <= hi) and all(np.linalg.norm(p - q) >= r for q in pts):
                pts.append(p)
        out[b] = pts
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
