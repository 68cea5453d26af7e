"""Batched evaluation of many controllers in fixed chunks: one compiled program per static config.

:func:`evaluate` scores B flat controller vectors (B, n_params) with
:func:`snakejax.task.objective.rollout` and returns an :class:`~snakejax.task.objective.Outcome`
whose leaves have shape (B,).  The terrain (a slope, or any Terrain), friction and dt are traced arguments of the
compiled function (changing them does not recompile); the worm spec, layout, objective
config, step count and dtype are static and select the cached compiled function
(:func:`~snakejax.engine.xla.compiled_evaluator`).

Reproducibility: the objective is chaotic, so a candidate's last bits matter.  The engine is
elementwise per candidate, so its bits depend neither on its position in a chunk nor on the
chunk size; :func:`evaluate` still runs fixed chunks (:data:`~snakejax.engine.xla.CHUNKS`, padding the last with
copies of the last candidate) so that one compiled program serves every batch, and compiles
with fast math only where :func:`snakejax.physics.algebra.fast_math_safe` holds (a chunk that
is a multiple of 64 per device), so every lane runs the vectorised loop body, and only on a
plane (on other terrains fast math was measured to split lanes 8–15 of a chunk).

For sweeps (vmap over slope, friction or dt as well) use :func:`~snakejax.engine.ground.evaluate_one` under your own
``vmap``, or :func:`snakejax.rollout` directly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from ..control.controller import ControllerLayout
from ..model.spec import WormSpec
from ..model.system import ContactParams
from ..model.terrain import Terrain
from ..model.variation import check_factors
from ..physics.simulate import DEFAULT_DT
from ..task.objective import ObjectiveConfig, Outcome
from .fused import kernel_for, kernel_lanes, lane_seeds
from .ground import ground_system
from .inputs import from_saved, prepare, resolve_terrain
from .xla import chunk_fn, compiled_evaluator, jit_sharded, use_fast_math


def evaluate(
    params: Float[ArrayLike, "B P"],
    *,
    spec: WormSpec | None = None,
    slope: float = 0.0,
    terrain: Terrain | None = None,
    terrains: int = 1,
    friction: float | None = None,
    dt: float = DEFAULT_DT,
    config: ObjectiveConfig | None = None,
    layout: ControllerLayout | None = None,
    contact: ContactParams | None = None,
    dtype=None,
    n_steps: int | None = None,
    chunk_size: int | None = None,
    validate: bool = True,
    engine: str = "auto",
    variation=None,
) -> Outcome:
    """Score a batch of flat controller vectors.

    Args:
        params: (B, n_params) or (n_params,) controllers (see :mod:`snakejax.control.controller`),
            or a :class:`~snakejax.control.files.SavedController` (what
            :func:`~snakejax.control.files.load_controller` returns), whose worm and layout are
            then the defaults of ``spec`` and ``layout``.
        spec: worm (default :class:`WormSpec`()).
        slope: plane slope ratio (rise per unit +x); the worm starts lying on it, facing uphill.
        terrain: any :class:`~snakejax.model.terrain.Terrain` instead of the plane (then
            ``slope`` stays 0; give it to the terrain).  A seeded terrain
            (:class:`~snakejax.model.terrain.Bumps`) may carry one seed per candidate (B,).
        terrains: K ≥ 1 fields per candidate of a seeded terrain, seeds ``seed + k``
            (domain randomisation); the outcome's leaves are then (B, K).
        friction: Coulomb coefficient; overrides ``contact.friction`` when given.
        dt: simulation step (s).
        config: objective settings (default :class:`ObjectiveConfig`()).
        layout: parameter layout (default: N = 9 nodes for ``spec.n_muscles`` muscles).
        contact: ground-contact constants (default :class:`ContactParams`()).
        dtype: float dtype of the simulation (default float32, whatever ``jax_enable_x64`` says).
        n_steps: simulated steps (default :func:`~snakejax.task.objective.horizon_steps`).
        chunk_size: candidates per compiled call (default :func:`~snakejax.engine.xla.default_chunk`); results
            depend neither on B nor on the chunk size.
        validate: check ``params`` against the layout's bounds (raise ``ValueError``).  Off,
            the bounds are not checked, but a non-finite parameter or a period that is not
            positive is still refused (it would score a meaningless rollout as valid).
        engine: ``"auto"`` (default), ``"kernel"`` or ``"jax"`` (:data:`~snakejax.engine.fused.ENGINES`).  The
            kernel runs all B candidates in one call (``chunk_size`` is then unused); each
            engine's bits depend neither on B nor on a candidate's position, but the two
            engines round differently, so a chaotic score differs between them.
        variation: each candidate's model variation, factors (B, 5) or one row (5,) for all
            (:class:`~snakejax.model.variation.ModelVariation`: ground stiffness, damping,
            friction, segment mass, torque; a :class:`ModelVariation` of (B,) or ()
            leaves works too); default: the model itself.  Runtime inputs of the kernel and
            the JAX engine alike: any values, no recompilation.

    Returns:
        :class:`~snakejax.task.objective.Outcome` with (B,) leaves ((), for a single vector;
        (B, K) or (K,) with ``terrains = K > 1``).
    """
    params, spec, layout = from_saved(params, spec, layout)
    terrain = resolve_terrain(terrain, slope)
    if not isinstance(terrains, (int, np.integer)) or terrains < 1:
        raise ValueError(f"terrains must be a positive integer, got {terrains!r}")
    if terrains > 1 and not terrain.seeded:
        raise ValueError(f"terrains={terrains} needs a seeded terrain (Bumps); {type(terrain).__name__} has one field")
    batch = (np.shape(params)[0] if np.ndim(params) == 2 else 1) * int(terrains)
    spec, config, layout, f, dt, contact, n_steps, chunk_size = prepare(
        spec, config, layout, dtype, dt, slope, friction, contact, n_steps, chunk_size, batch=batch
    )
    theta = layout.validate(params) if validate else _physical(layout, params)
    single = theta.ndim == 1
    theta = np.atleast_2d(theta)
    if theta.ndim != 2 or theta.shape[1] != layout.n_params:
        raise ValueError(f"params must have shape (B, {layout.n_params}), got {np.shape(params)}")
    n_cand = theta.shape[0]
    if n_cand == 0:
        raise ValueError("params holds no candidates")
    K = int(terrains)
    seeds = lane_seeds(terrain, n_cand, K)
    factors = None if variation is None else check_factors(variation, n_cand)
    theta = np.repeat(theta, K, axis=0) if K > 1 else theta
    if factors is not None and K > 1:
        factors = np.repeat(factors, K, axis=0)
    B = theta.shape[0]
    kern = kernel_for(engine, spec, layout, config, f, terrain, contact)
    if kern is not None:
        kernel, shared = kern
        lanes = kernel_lanes(theta, f, seeds, factors, xp=jnp)
        out = kernel.ffi(lanes, shared + [jnp.asarray(dt, f)], int(n_steps))
        if K > 1:
            out = jax.tree_util.tree_map(lambda x: jnp.reshape(x, (n_cand, K)), out)
        return jax.tree_util.tree_map(lambda x: x[0], out) if single else out
    fn = compiled_evaluator(spec, layout, config, int(n_steps), f.name, use_fast_math(chunk_size, terrain))
    pad = (-B) % chunk_size
    if pad:
        theta = np.concatenate([theta, np.repeat(theta[-1:], pad, axis=0)])
        seeds = np.concatenate([seeds, np.repeat(seeds[-1:], pad)])
        if factors is not None:
            factors = np.concatenate([factors, np.repeat(factors[-1:], pad, axis=0)])
    thetas, seeds = jnp.asarray(theta, f), jnp.asarray(seeds)
    factors = None if factors is None else jnp.asarray(factors, f)
    dt_a = jnp.asarray(dt, f)
    parts = [fn(thetas[i : i + chunk_size], seeds[i : i + chunk_size],
                None if factors is None else factors[i : i + chunk_size], terrain, contact, dt_a)
             for i in range(0, thetas.shape[0], chunk_size)]
    out = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[:B], *parts)
    if K > 1:
        out = jax.tree_util.tree_map(lambda x: jnp.reshape(x, (n_cand, K)), out)
    return jax.tree_util.tree_map(lambda x: x[0], out) if single else out


def _physical(layout, params) -> np.ndarray:
    """``params`` as numpy, refusing what no rollout can score (``validate=False`` skips only
    the box): a non-finite entry, or a period that is not positive."""
    theta = np.asarray(params)
    if theta.ndim in (1, 2) and theta.shape[-1] == layout.n_params and np.issubdtype(theta.dtype, np.number):
        flat = theta.reshape(-1, layout.n_params)
        bad = ~np.isfinite(flat)
        if bad.any():
            b, i = np.argwhere(bad)[0]
            raise ValueError(f"controller parameter {layout.names()[i]} (candidate {b}) is not finite: {float(flat[b, i])}")
        period = flat[:, layout.period_index]
        if np.any(period <= 0):
            b = int(np.argmax(period <= 0))
            raise ValueError(f"controller period (candidate {b}) must be positive, got {float(period[b])}")
    return theta


def as_records(outcome: Outcome) -> list[dict]:
    """Plain-Python per-candidate dicts (for JSON / printing); invalid speeds become ``None``."""
    leaves = {k: np.atleast_1d(np.asarray(getattr(outcome, k))) for k in Outcome.__dataclass_fields__}
    n = len(leaves["score"])
    recs = []
    for i in range(n):
        r = {}
        for k, v in leaves.items():
            x = v[i]
            if v.dtype == bool:
                r[k] = bool(x)
            else:
                x = float(x)
                r[k] = x if np.isfinite(x) else None
        if r["blew_up"]:
            r["score"] = r["surrogate"] = None
        recs.append(r)
    return recs


def evaluate_trajectory(
    params: Float[ArrayLike, " P"],
    *,
    frame_dt: float = 0.04,
    spec: WormSpec | None = None,
    slope: float = 0.0,
    terrain: Terrain | None = None,
    friction: float | None = None,
    dt: float = DEFAULT_DT,
    config: ObjectiveConfig | None = None,
    layout: ControllerLayout | None = None,
    contact: ContactParams | None = None,
    dtype=None,
    n_steps: int | None = None,
    chunk_size: int | None = None,
    engine: str = "auto",
    variation=None,
):
    """Score one controller exactly as :func:`evaluate` does and return its recorded motion.

    The rollouts are chaotic, so a re-simulation compiled differently can end somewhere
    else entirely; this runs the chunk :func:`evaluate` would (copies of ``params``) through
    the same step loop, recording a frame every ``frame_dt`` seconds, so the pictures show
    the motion that was scored.  Arguments as :func:`evaluate` (a seeded ``terrain`` uses
    its one scalar seed; ``variation`` is one row of factors (5,)); with the kernel engine the recording kernel runs the same
    generated step code as the scoring kernel, so the outcome is bit-identical to
    :func:`evaluate`'s.

    Returns:
        ``(system, outcome, frames)``: the model, the :class:`Outcome` (scalars) and the
        recorded states as one :class:`~snakejax.model.state.State` whose batch axis is
        time, shape (T,) with T frames, starting with the initial state.
    """
    params, spec, layout = from_saved(params, spec, layout)
    terrain = resolve_terrain(terrain, slope)
    spec, config, layout, f, dt, contact, n_steps, chunk_size = prepare(
        spec, config, layout, dtype, dt, slope, friction, contact, n_steps, chunk_size
    )
    theta = layout.validate(params)
    if theta.ndim != 1:
        raise ValueError(f"evaluate_trajectory takes one parameter vector, got shape {theta.shape}")
    factors = None if variation is None else check_factors(variation, 1)
    k = max(1, int(round(frame_dt / dt)))
    n_steps = -(-int(n_steps) // k) * k
    kern = kernel_for(engine, spec, layout, config, f, terrain, contact, record_every=k)
    if kern is not None:
        kernel, shared = kern
        lanes = kernel_lanes(theta[None], f, lane_seeds(terrain, 1), factors, xp=jnp)
        seeds1 = lanes[1]
        outcome, recorded = kernel.ffi(lanes, shared + [jnp.asarray(dt, f)], n_steps // k)
        outcome, recorded = jax.tree_util.tree_map(lambda x: x[0], (outcome, recorded))
        system = ground_system(spec, contact, terrain.reseeded(seeds1[0]) if terrain.seeded else terrain, f,
                               None if factors is None else jnp.asarray(factors[0], f))
        return system, outcome, _frames(system, recorded)
    thetas = jnp.asarray(np.repeat(theta[None], chunk_size, axis=0), f)
    seeds = jnp.asarray(lane_seeds(terrain, 1)[np.zeros(chunk_size, int)])
    lane_factors = None if factors is None else jnp.asarray(np.repeat(factors, chunk_size, axis=0), f)
    dt_a = jnp.asarray(dt, f)
    run = chunk_fn(spec, layout, config, n_steps, f.name, record_every=k)

    def lane0(ths, seeds, factors, terrain, contact, dt_a):
        outcome, rec = run(ths, seeds, factors, terrain, contact, dt_a)
        return jax.tree_util.tree_map(lambda x: x[..., 0], (outcome, rec))

    outcome, recorded = jit_sharded(lane0, use_fast_math(chunk_size, terrain))(thetas, seeds, lane_factors, terrain,
                                                                              contact, dt_a)
    system = ground_system(spec, contact, terrain.reseeded(seeds[0]) if terrain.seeded else terrain, f,
                           None if factors is None else jnp.asarray(factors[0], f))
    return system, outcome, _frames(system, recorded)


def _frames(system, recorded):
    """The initial state followed by the recorded states (n, ...) as one State of batch (n + 1,)."""
    from ..physics.kinematics import initial_state

    s0 = initial_state(system)
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[..., None], jnp.moveaxis(b, 0, -1)], -1), s0,
                                  recorded)
