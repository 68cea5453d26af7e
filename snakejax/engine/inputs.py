"""Boundary checks of an evaluation: defaults and one clear ``ValueError`` per bad input.

:func:`prepare` resolves the worm, objective, layout, dtype, dt, contact, step count and chunk
size of :func:`~snakejax.engine.evaluate.evaluate` and friends; :func:`resolve_terrain` the
ground; :func:`check_dtype` the precision (float32 unless asked, whatever ``jax_enable_x64``
says).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..control.controller import ControllerLayout
from ..model.spec import WormSpec
from ..model.system import ContactParams
from ..model.terrain import Plane, Terrain
from ..task.objective import ObjectiveConfig, horizon_steps
from .xla import default_chunk


def check_dtype(dtype):
    # float32 unless asked: the global x64 flag must not change a score (a notebook with x64 on
    # and the CLI would otherwise disagree on the same controller).
    f = jnp.dtype(jnp.float32 if dtype is None else dtype)
    if not jnp.issubdtype(f, jnp.floating):
        raise ValueError(f"dtype must be a floating dtype, got {f}")
    if f == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype float64 needs jax_enable_x64 (jax.config.update('jax_enable_x64', True))")
    return f


def resolve_terrain(terrain, slope):
    if terrain is None:
        return Plane(slope)
    if not isinstance(terrain, Terrain):
        raise ValueError(f"terrain must be a snakejax Terrain (Plane, Bumps, HeightField), got {type(terrain).__name__}")
    if slope:
        raise ValueError("give the slope through the terrain (e.g. Bumps(slope=...)), not both slope= and terrain=")
    return terrain


def prepare(spec, config, layout, dtype, dt, slope, friction, contact, n_steps, chunk_size, batch=None):
    """Defaults and boundary checks shared by :func:`evaluate` and :func:`evaluate_trajectory`."""
    n_dev = len(jax.local_devices())
    if chunk_size is None:
        chunk_size = default_chunk(batch, n_dev)
    elif n_dev > 1 and isinstance(chunk_size, (int, np.integer)) and chunk_size % n_dev:
        raise ValueError(f"chunk_size={chunk_size} must be a multiple of the {n_dev} devices the chunk is split over")
    spec = WormSpec() if spec is None else spec
    config = ObjectiveConfig() if config is None else config
    layout = ControllerLayout(n_muscles=spec.n_muscles) if layout is None else layout
    if layout.n_muscles != spec.n_muscles:
        raise ValueError(f"controller layout has {layout.n_muscles} muscles but the worm spec has {spec.n_muscles}")
    f = check_dtype(dtype)
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be positive and finite, got {dt!r}")
    for name, v in (("slope", slope), ("friction", friction)):
        if v is not None and not np.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v!r}")
    if friction is not None and friction < 0:
        raise ValueError(f"friction must be >= 0, got {friction!r}")
    if not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    n_steps = horizon_steps(config, dt) if n_steps is None else n_steps
    if not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    contact = ContactParams() if contact is None else contact
    if friction is not None:
        contact = eqx.tree_at(lambda c: c.friction, contact, jnp.asarray(friction, contact.friction.dtype))
    return spec, config, layout, f, dt, contact, n_steps, chunk_size


def from_saved(params, spec, layout):
    """``(params, spec, layout)``: a :class:`~snakejax.control.files.SavedController` given as
    ``params`` supplies its parameters, and its worm and layout where ``spec`` / ``layout`` are
    None; anything else passes through."""
    from ..control.files import SavedController

    if isinstance(params, SavedController):
        return params.params, params.spec if spec is None else spec, params.layout if layout is None else layout
    return params, spec, layout
