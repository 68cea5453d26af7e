"""Test configuration: float64 available, persistent compilation cache, shared fixtures."""

import os
import pathlib

import jax

jax.config.update("jax_enable_x64", True)
_cache = os.environ.get("SNAKEJAX_JAX_CACHE", str(pathlib.Path(__file__).resolve().parents[1] / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
