"""Test configuration: float64 available, persistent compilation cache, shared fixtures."""

import os

import jax

jax.config.update("jax_enable_x64", True)
# The persistent compilation cache is opt-in (SNAKEJAX_JAX_CACHE=DIR): it speeds up repeated local
# runs, but CI starts from nothing, runs the tests in parallel workers (pytest-xdist), and once saw
# XLA abort while serialising an executable into it late in a long run.
_cache = os.environ.get("SNAKEJAX_JAX_CACHE")
if _cache:
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


# The longest files first, so that the two xdist workers (``--dist loadfile``) finish together.
_LONGEST_FIRST = (  # worker-seconds per file, measured in a profiled two-worker run, largest first
    "test_train.py",
    "test_kernel.py",
    "test_physics.py",
    "test_engine.py",
    "test_terrain.py",
    "test_gait.py",
    "test_simulator_api.py",
    "test_anneal.py",
    "test_steering.py",
    "test_notebooks.py",
    "test_evaluate.py",
    "test_optimize.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
