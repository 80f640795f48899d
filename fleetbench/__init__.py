"""fleetbench: a benchmark suite for safe, energy-aware multi-robot reinforcement learning.

One installed name. Its subpackages live in the repository's top-level folders (``common/``,
``scenarios/``, ``algorithms/``, ``bench/``, ``analysis/``) and are installed as
``fleetbench.common``, ``fleetbench.scenarios``, ... by pyproject.toml's ``package-dir`` mapping:

    from fleetbench import scenarios
    env = scenarios.make("navigation-n7", num_envs=16, seed=0)

Importing ``fleetbench`` alone imports none of them (the command line starts fast).
"""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("fleetbench")
except _metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"
