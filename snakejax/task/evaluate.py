"""Batched evaluation of many controllers in fixed chunks: one compiled program per static config.

:func:`evaluate` scores B flat controller vectors (B, n_params) with
:func:`snakejax.task.objective.rollout` and returns an :class:`~snakejax.task.objective.Outcome`
whose leaves have shape (B,).  The terrain (a slope, or any Terrain), friction and dt are traced arguments of the
compiled function (changing them does not recompile); the worm spec, layout, objective
config, step count and dtype are static and select the cached compiled function
(:func:`compiled_evaluator`).

Reproducibility: the objective is chaotic, so a candidate's last bits matter.  The engine is
elementwise per candidate, so its bits depend neither on its position in a chunk nor on the
chunk size; :func:`evaluate` still runs fixed chunks (:data:`CHUNKS`, padding the last with
copies of the last candidate) so that one compiled program serves every batch, and compiles
with fast math only where :func:`snakejax.physics.algebra.fast_math_safe` holds (a chunk that
is a multiple of 64 per device), so every lane runs the vectorised loop body, and only on a
plane (on other terrains fast math was measured to split lanes 8–15 of a chunk).

For sweeps (vmap over slope, friction or dt as well) use :func:`evaluate_one` under your own
``vmap``, or :func:`snakejax.rollout` directly.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from ..control.controller import ControllerLayout
from ..model.spec import WormSpec
from ..model.system import ContactParams, System, jax_tree_cast, make_system
from ..model.terrain import Plane, Terrain
from ..model.variation import VARIATION_FIELDS, ModelVariation, check_factors
from ..physics import algebra as al
from ..physics.simulate import DEFAULT_DT
from .objective import ObjectiveConfig, Outcome, horizon_steps, rollout

CHUNKS = (64, 256, 1024)
"""Chunk sizes :func:`evaluate` picks from: the smallest that holds the batch (per device),
else the largest.  Large chunks amortise XLA:CPU's per-kernel cost; every size is a
multiple of :data:`snakejax.physics.algebra.FAST_MATH_LANES`."""


def default_chunk(batch: int | None = None, n_devices: int = 1) -> int:
    """The chunk :func:`evaluate` uses for ``batch`` candidates (a multiple of ``n_devices``)."""
    per = -(-int(1 if batch is None else batch) // n_devices)
    return n_devices * next((c for c in CHUNKS if c >= per), CHUNKS[-1])


def evaluate_one(
    theta: Float[ArrayLike, " P"],
    slope: Float[ArrayLike, ""],
    contact: ContactParams,
    dt: Float[ArrayLike, ""],
    *,
    spec: WormSpec,
    layout: ControllerLayout,
    config: ObjectiveConfig,
    n_steps: int,
    dtype,
) -> Outcome:
    """Score one candidate on a plane of ``slope`` with ``contact`` (all traceable).

    Builds the :class:`~snakejax.model.system.System` inside, so ``vmap`` over ``slope``, the
    contact leaves (e.g. friction) and ``dt`` works; keyword arguments are static.
    """
    return rollout(ground_system(spec, contact, slope, dtype), theta, dt, n_steps, layout=layout, config=config)


@functools.lru_cache(maxsize=16)
def _spec_system(spec: WormSpec, dtype: str) -> System:
    with jax.ensure_compile_time_eval():  # concrete even when first asked for inside a trace
        return make_system(spec, dtype=dtype)


def ground_system(spec: WormSpec, contact: ContactParams, terrain, dtype, factors=None) -> System:
    """The :class:`System` of ``spec`` on ``terrain`` (a :class:`Terrain`, or a slope ratio for
    a :class:`Plane`) with ``contact``.

    The worm's own leaves (masses, inertias, hinge points, muscle map) stay concrete even
    inside ``jit``, so :class:`~snakejax.physics.params.Params` folds them into the step;
    only the ground (``contact``, the terrain's leaves) and the model ``factors`` (``(*batch,
    5)``, :class:`~snakejax.model.variation.ModelVariation` order; None: the model itself) are
    traced, so changing them does not recompile.
    """
    base = _spec_system(spec, jnp.dtype(dtype).name)
    terrain = terrain if isinstance(terrain, Terrain) else Plane(terrain)
    ground = jax_tree_cast((contact, terrain), base.dtype)
    system = eqx.tree_at(lambda s: (s.contact, s.terrain), base, ground)
    if factors is None:
        return system
    variation = ModelVariation(*(jnp.asarray(factors[..., i], base.dtype) for i in range(len(VARIATION_FIELDS))))
    return eqx.tree_at(lambda s: s.variation, system, variation, is_leaf=lambda x: x is None)


def _chunk_fn(spec, layout, config, n_steps, dtype, record_every=None):
    def batch(thetas, seeds, factors, terrain, contact, dt):
        # A seeded terrain (Bumps) gets one field per lane; others ignore the seeds.
        system = ground_system(spec, contact, terrain.reseeded(seeds) if terrain.seeded else terrain, dtype, factors)
        return rollout(system, thetas, dt, n_steps, layout=layout, config=config, record_every=record_every)

    return batch


def _jit_sharded(fn, fast_math):
    devices = jax.local_devices()  # this process's: in a multi-process run jax.devices() holds all
    if len(devices) > 1:
        # Several devices (e.g. XLA_FLAGS=--xla_force_host_platform_device_count=2, one per
        # core): split each chunk's candidates over them.  Every op is per candidate, so XLA
        # partitions the rollout without communication and the bits do not change.
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        mesh = Mesh(np.asarray(devices), ("batch",))
        rep = NamedSharding(mesh, PartitionSpec())
        shardings = (NamedSharding(mesh, PartitionSpec("batch", None)), NamedSharding(mesh, PartitionSpec("batch")),
                     NamedSharding(mesh, PartitionSpec("batch", None)), rep, rep, rep)
        return al.jit(fn, fast_math=fast_math, in_shardings=shardings)
    return al.jit(fn, fast_math=fast_math)


@functools.lru_cache(maxsize=32)
def compiled_evaluator(
    spec: WormSpec,
    layout: ControllerLayout,
    config: ObjectiveConfig,
    n_steps: int,
    dtype: str,
    fast_math: bool = True,
):
    """The jitted chunk evaluator for one static configuration (cached).

    ``fast_math`` compiles with :data:`snakejax.physics.algebra.FAST_MATH_OPTIONS`;
    :func:`evaluate` turns it off for chunks that are not a multiple of
    :data:`~snakejax.physics.algebra.FAST_MATH_LANES` per device.

    Returns:
        ``fn(thetas (C, P), seeds (C,) uint32, factors (C, 5) or None, terrain, contact, dt)
        -> Outcome`` with (C,) leaves (``seeds`` pick each lane's field of a seeded terrain;
        others ignore them; ``factors`` are each lane's model variation, None the model itself).
    """
    return _jit_sharded(_chunk_fn(spec, layout, config, n_steps, dtype), fast_math)


ENGINES = ("auto", "kernel", "jax")
"""Engines :func:`evaluate` runs: ``"kernel"`` (the fused CPU kernel generated from the
engine, :mod:`snakejax.kernel`), ``"jax"`` (the XLA-compiled engine), ``"auto"`` (the
kernel where it builds, else the JAX engine with one warning; ``SNAKEJAX_KERNEL=0`` picks
the JAX engine)."""


def _flat_ground(terrain, contact, f):
    """Terrain and contact as (treedef, leaves) in dtype ``f``; a seeded terrain's own seed is
    replaced by a scalar (each lane's seed is a kernel input)."""
    if terrain.seeded:
        terrain = terrain.reseeded(np.uint32(0))
    tleaves, ttree = jax.tree_util.tree_flatten(jax_tree_cast(terrain, f))
    cleaves, ctree = jax.tree_util.tree_flatten(jax_tree_cast(contact, f))
    return ttree, ctree, [jnp.asarray(x) for x in tleaves], [jnp.asarray(x) for x in cleaves]


@functools.lru_cache(maxsize=32)
def kernel_evaluator(spec: WormSpec, layout: ControllerLayout, config: ObjectiveConfig, dtype: str, ground_avals,
                     record_every: int | None = None):
    """The fused CPU kernel of :func:`rollout` for one static configuration (cached; built on
    first use, see :mod:`snakejax.kernel`).

    ``ground_avals`` is ``(terrain treedef, contact treedef, ((shape, dtype), ...))`` of the
    ground's leaves.  The kernel's runtime count is ``n_steps`` (``n_steps // record_every``
    when recording).  Raises :class:`~snakejax.kernel.build.KernelUnavailable` or
    :class:`~snakejax.kernel.codegen.UnsupportedPrimitive`.
    """
    from ..kernel import codegen

    n = codegen.RUNTIME_LENGTH * (record_every or 1)
    return _make_ground_kernel(
        lambda system, theta, dt: rollout(system, theta, dt, n, layout=layout, config=config,
                                          record_every=record_every),
        spec, layout, jnp.dtype(dtype), ground_avals)


def _make_ground_kernel(fn, spec, layout, f, ground_avals):
    """The kernel of ``fn(system, theta, dt)`` for one candidate on the ground ``ground_avals``
    (:func:`kernel_evaluator`): lane inputs theta (P,), the field seed and the model
    variation's factors (5,) (ones: the model itself, the same bits), shared inputs the
    terrain's and contact's leaves and dt."""
    from ..kernel import rollout as kr

    ttree, ctree, avals = ground_avals
    nt = ttree.num_leaves

    def one(theta, seed, factors, *shared):
        terrain = jax.tree_util.tree_unflatten(ttree, shared[:nt])
        contact = jax.tree_util.tree_unflatten(ctree, shared[nt:-1])
        if terrain.seeded:
            terrain = terrain.reseeded(seed)
        return fn(ground_system(spec, contact, terrain, f, factors), theta, shared[-1])

    lane = [jnp.zeros(layout.n_params, f), jnp.zeros((), jnp.uint32), jnp.ones(len(VARIATION_FIELDS), f)]
    shared = [jnp.zeros(shape, d) for shape, d in avals] + [jnp.zeros((), f)]
    return kr.make_kernel(one, lane, shared, f)


@functools.lru_cache(maxsize=16)
def kernel_gradient(spec: WormSpec, layout: ControllerLayout, config: ObjectiveConfig, dtype: str, ground_avals,
                    target: str, checkpoint_every: int | None, remat_steps: bool = False):
    """The fused value-and-gradient kernel of ``rollout(...).<target>`` (cached; built on first
    use), generated from ``jax.value_and_grad`` of the rollout of one candidate.  With
    ``checkpoint_every=k`` the forward loop stores each block's start state and the backward
    loop recomputes a block and sweeps it in reverse (its runtime count is the number of
    blocks); with ``None`` the forward loop stores every step's start state (runtime count:
    steps).  ``remat_steps`` re-linearises each step just before transposing it instead of
    taping its residuals (see :func:`snakejax.task.objective.rollout`).  Outputs ``(Outcome,
    grad (P,))`` per candidate, the gradient of ``Outcome.<target>``."""
    from ..kernel import codegen

    k = None if checkpoint_every is None else int(checkpoint_every)

    def value_and_grad(system, theta, dt):
        def value(th):
            out = rollout(system, th, dt, codegen.RUNTIME_LENGTH * (k or 1), layout=layout, config=config,
                          checkpoint_every=k, remat_steps=remat_steps)
            return getattr(out, target), out

        (_, outcome), grad = jax.value_and_grad(value, has_aux=True)(theta)
        return outcome, grad

    return _make_ground_kernel(value_and_grad, spec, layout, jnp.dtype(dtype), ground_avals)


def _ground_avals(terrain, contact, f):
    ttree, ctree, tl, cl = _flat_ground(terrain, contact, f)
    return (ttree, ctree, tuple((tuple(x.shape), x.dtype.name) for x in tl + cl)), tl + cl


def kernel_wanted(engine) -> bool:
    """Whether ``engine`` (one of :data:`ENGINES`) asks for the kernel and it is enabled;
    ``engine="kernel"`` with the kernel disabled raises ``KernelUnavailable``."""
    from ..kernel import build

    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    if engine == "jax":
        return False
    if not build.enabled():
        if engine == "kernel":
            raise build.KernelUnavailable("the kernel is disabled (SNAKEJAX_KERNEL=0)")
        return False
    return True


def kernel_or_fallback(engine, make):
    """``make()``, or None with one warning where the kernel cannot be built (``engine="auto"``);
    ``engine="kernel"`` re-raises."""
    from ..kernel import build, codegen

    try:
        return make()
    except (build.KernelUnavailable, codegen.UnsupportedPrimitive) as e:
        if engine == "kernel":
            raise
        build.warn_fallback(str(e).splitlines()[0] if str(e) else type(e).__name__)
        return None


def _kernel_for(engine, spec, layout, config, f, terrain, contact, record_every=None):
    """(kernel, shared inputs), or None to use the JAX engine."""
    if not kernel_wanted(engine):
        return None
    avals, leaves = _ground_avals(terrain, contact, f)
    kern = kernel_or_fallback(engine, lambda: kernel_evaluator(spec, layout, config, f.name, avals, record_every))
    return None if kern is None else (kern, leaves)


def _check_dtype(dtype):
    # float32 unless asked: the global x64 flag must not change a score (a notebook with x64 on
    # and the CLI would otherwise disagree on the same controller).
    f = jnp.dtype(jnp.float32 if dtype is None else dtype)
    if not jnp.issubdtype(f, jnp.floating):
        raise ValueError(f"dtype must be a floating dtype, got {f}")
    if f == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype float64 needs jax_enable_x64 (jax.config.update('jax_enable_x64', True))")
    return f


def _fast_math(chunk_size, terrain=None):
    # Measured: on a non-plane terrain the fast-math program lets lanes 8-15 of a chunk round
    # differently (XLA:CPU fuses the terrain into the contact loops differently), so those
    # compile plain and every lane stays bit-identical.
    plane = terrain is None or isinstance(terrain, Plane)
    return plane and al.fast_math_safe(chunk_size, len(jax.local_devices()))


def _terrain(terrain, slope):
    if terrain is None:
        return Plane(slope)
    if not isinstance(terrain, Terrain):
        raise ValueError(f"terrain must be a snakejax Terrain (Plane, Bumps, HeightField), got {type(terrain).__name__}")
    if slope:
        raise ValueError("give the slope through the terrain (e.g. Bumps(slope=...)), not both slope= and terrain=")
    return terrain


def _lane_seeds(terrain, n: int, replicas: int = 1) -> np.ndarray:
    """(n·replicas,) uint32 field seeds: candidate b's replica k gets seed_b + k."""
    if not terrain.seeded:
        return np.zeros(n * replicas, np.uint32)
    base = np.asarray(terrain.seed, np.int64)
    if base.ndim == 0:
        base = np.full(n, base)
    elif base.shape != (n,):
        raise ValueError(f"terrain seeds must be a scalar or one per candidate ({n},), got shape {base.shape}")
    return ((base[:, None] + np.arange(replicas)[None]) % 2**32).astype(np.uint32).reshape(-1)


def _prepare(spec, config, layout, dtype, dt, slope, friction, contact, n_steps, chunk_size, batch=None):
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
    f = _check_dtype(dtype)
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
        params: (B, n_params) or (n_params,) controllers (see :mod:`snakejax.control.controller`).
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
        chunk_size: candidates per compiled call (default :func:`default_chunk`); results
            depend neither on B nor on the chunk size.
        validate: check ``params`` against the layout's bounds (raise ``ValueError``).  Off,
            the bounds are not checked, but a non-finite parameter or a period that is not
            positive is still refused (it would score a meaningless rollout as valid).
        engine: ``"auto"`` (default), ``"kernel"`` or ``"jax"`` (:data:`ENGINES`).  The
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
    terrain = _terrain(terrain, slope)
    if not isinstance(terrains, (int, np.integer)) or terrains < 1:
        raise ValueError(f"terrains must be a positive integer, got {terrains!r}")
    if terrains > 1 and not terrain.seeded:
        raise ValueError(f"terrains={terrains} needs a seeded terrain (Bumps); {type(terrain).__name__} has one field")
    batch = (np.shape(params)[0] if np.ndim(params) == 2 else 1) * int(terrains)
    spec, config, layout, f, dt, contact, n_steps, chunk_size = _prepare(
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
    seeds = _lane_seeds(terrain, n_cand, K)
    factors = None if variation is None else check_factors(variation, n_cand)
    theta = np.repeat(theta, K, axis=0) if K > 1 else theta
    if factors is not None and K > 1:
        factors = np.repeat(factors, K, axis=0)
    B = theta.shape[0]
    kern = _kernel_for(engine, spec, layout, config, f, terrain, contact)
    if kern is not None:
        kernel, shared = kern
        lanes = kernel_lanes(theta, f, seeds, factors, xp=jnp)
        out = kernel.ffi(lanes, shared + [jnp.asarray(dt, f)], int(n_steps))
        if K > 1:
            out = jax.tree_util.tree_map(lambda x: jnp.reshape(x, (n_cand, K)), out)
        return jax.tree_util.tree_map(lambda x: x[0], out) if single else out
    fn = compiled_evaluator(spec, layout, config, int(n_steps), f.name, _fast_math(chunk_size, terrain))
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


def kernel_lanes(thetas, dtype, seeds=None, factors=None, xp=np) -> list:
    """The kernel's lane inputs for controllers ``thetas`` (n, P): the controllers, each lane's
    field seed (n,) uint32 (default zeros) and model factors (n, 5) (default ones: the model
    itself), as ``xp`` arrays (numpy for :meth:`~snakejax.kernel.rollout.Kernel.numpy`,
    ``jax.numpy`` for ``ffi``)."""
    n = int(np.shape(thetas)[0])
    seeds = np.zeros(n, np.uint32) if seeds is None else seeds
    factors = np.ones((n, len(VARIATION_FIELDS))) if factors is None else factors
    return [xp.asarray(thetas, dtype), xp.asarray(seeds, np.uint32), xp.asarray(factors, dtype)]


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
    terrain = _terrain(terrain, slope)
    spec, config, layout, f, dt, contact, n_steps, chunk_size = _prepare(
        spec, config, layout, dtype, dt, slope, friction, contact, n_steps, chunk_size
    )
    theta = layout.validate(params)
    if theta.ndim != 1:
        raise ValueError(f"evaluate_trajectory takes one parameter vector, got shape {theta.shape}")
    factors = None if variation is None else check_factors(variation, 1)
    k = max(1, int(round(frame_dt / dt)))
    n_steps = -(-int(n_steps) // k) * k
    kern = _kernel_for(engine, spec, layout, config, f, terrain, contact, record_every=k)
    if kern is not None:
        kernel, shared = kern
        lanes = kernel_lanes(theta[None], f, _lane_seeds(terrain, 1), factors, xp=jnp)
        seeds1 = lanes[1]
        outcome, recorded = kernel.ffi(lanes, shared + [jnp.asarray(dt, f)], n_steps // k)
        outcome, recorded = jax.tree_util.tree_map(lambda x: x[0], (outcome, recorded))
        system = ground_system(spec, contact, terrain.reseeded(seeds1[0]) if terrain.seeded else terrain, f,
                               None if factors is None else jnp.asarray(factors[0], f))
        return system, outcome, _frames(system, recorded)
    thetas = jnp.asarray(np.repeat(theta[None], chunk_size, axis=0), f)
    seeds = jnp.asarray(_lane_seeds(terrain, 1)[np.zeros(chunk_size, int)])
    lane_factors = None if factors is None else jnp.asarray(np.repeat(factors, chunk_size, axis=0), f)
    dt_a = jnp.asarray(dt, f)
    run = _chunk_fn(spec, layout, config, n_steps, f.name, record_every=k)

    def lane0(ths, seeds, factors, terrain, contact, dt_a):
        outcome, rec = run(ths, seeds, factors, terrain, contact, dt_a)
        return jax.tree_util.tree_map(lambda x: x[..., 0], (outcome, rec))

    outcome, recorded = _jit_sharded(lane0, _fast_math(chunk_size, terrain))(thetas, seeds, lane_factors, terrain,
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
