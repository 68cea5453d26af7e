"""The fused CPU kernel as an engine: which engine runs, and the kernel's inputs.

:data:`ENGINES` names the engines; :func:`kernel_wanted` and :func:`kernel_or_fallback` choose
between the kernel (:mod:`snakejax.kernel`, built on first use) and the JAX engine, warning once
where the kernel cannot be built.  :func:`kernel_evaluator` and :func:`kernel_gradient` are the
kernels of one candidate's scored rollout and of its value and gradient on a given ground
(:func:`ground_avals`: the shapes of the terrain's and contact's leaves, the kernel's shared
inputs); :func:`kernel_lanes` and :func:`lane_seeds` build the per-lane inputs (controller,
field seed, model factors).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..control.controller import ControllerLayout
from ..model.spec import WormSpec
from ..model.system import jax_tree_cast
from ..model.variation import VARIATION_FIELDS
from ..task.objective import ObjectiveConfig, rollout
from .ground import ground_system

ENGINES = ("auto", "kernel", "jax")
"""Engines :func:`evaluate` runs: ``"kernel"`` (the fused CPU kernel generated from the
engine, :mod:`snakejax.kernel`), ``"jax"`` (the XLA-compiled engine), ``"auto"`` (the
kernel where it builds, else the JAX engine with one warning; ``SNAKEJAX_KERNEL=0`` picks
the JAX engine)."""


def flat_ground(terrain, contact, f):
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
    return make_ground_kernel(
        lambda system, theta, dt: rollout(system, theta, dt, n, layout=layout, config=config,
                                          record_every=record_every),
        spec, layout, jnp.dtype(dtype), ground_avals)


def make_ground_kernel(fn, spec, layout, f, ground_avals):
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

    return make_ground_kernel(value_and_grad, spec, layout, jnp.dtype(dtype), ground_avals)


def ground_avals_of(terrain, contact, f):
    ttree, ctree, tl, cl = flat_ground(terrain, contact, f)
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


def kernel_for(engine, spec, layout, config, f, terrain, contact, record_every=None):
    """(kernel, shared inputs), or None to use the JAX engine."""
    if not kernel_wanted(engine):
        return None
    avals, leaves = ground_avals_of(terrain, contact, f)
    kern = kernel_or_fallback(engine, lambda: kernel_evaluator(spec, layout, config, f.name, avals, record_every))
    return None if kern is None else (kern, leaves)


def lane_seeds(terrain, n: int, replicas: int = 1) -> np.ndarray:
    """(n·replicas,) uint32 field seeds: candidate b's replica k gets seed_b + k."""
    if not terrain.seeded:
        return np.zeros(n * replicas, np.uint32)
    base = np.asarray(terrain.seed, np.int64)
    if base.ndim == 0:
        base = np.full(n, base)
    elif base.shape != (n,):
        raise ValueError(f"terrain seeds must be a scalar or one per candidate ({n},), got shape {base.shape}")
    return ((base[:, None] + np.arange(replicas)[None]) % 2**32).astype(np.uint32).reshape(-1)


def kernel_lanes(thetas, dtype, seeds=None, factors=None, xp=np) -> list:
    """The kernel's lane inputs for controllers ``thetas`` (n, P): the controllers, each lane's
    field seed (n,) uint32 (default zeros) and model factors (n, 5) (default ones: the model
    itself), as ``xp`` arrays (numpy for :meth:`~snakejax.kernel.rollout.Kernel.numpy`,
    ``jax.numpy`` for ``ffi``)."""
    n = int(np.shape(thetas)[0])
    seeds = np.zeros(n, np.uint32) if seeds is None else seeds
    factors = np.ones((n, len(VARIATION_FIELDS))) if factors is None else factors
    return [xp.asarray(thetas, dtype), xp.asarray(seeds, np.uint32), xp.asarray(factors, dtype)]
