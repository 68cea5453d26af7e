"""Gradients of the objective with respect to the 3N+1 controller parameters.

The objective (:func:`snakejax.task.objective.rollout`) is a scan of ``n_steps`` simulator steps;
its value is one scalar of the :class:`~snakejax.task.objective.Outcome` (the smooth ``surrogate``
by default, or ``score``, ``speed``, ``distance``) and the parameters are the flat
controller vector θ (``ControllerLayout.n_params`` = 28 for the default worm).  Two ways to
differentiate it:

* **reverse mode** (``mode="reverse"``): one backward sweep gives all 28 partials.  The
  backward pass needs the forward trajectory; with ``checkpoint_every=k`` only the state at
  every k-th step is stored and each block of k steps is recomputed on the way back, so
  memory is O(n/k + k) states instead of O(n) (``"auto"`` picks k ≈ √n) for about one
  extra forward pass of compute.
* **forward mode** (``mode="forward"``): the 28 tangent directions are pushed alongside
  the forward pass (``jax.jvp`` vmapped over the basis, i.e. ``jax.jacfwd``); the primal is
  computed once, memory does not grow with n, and the cost grows with the 28 directions.

Which is cheaper is measured, not assumed (``experiments/gradient_cost.py`` times both and
reads the compiled programs' memory; the numbers are in docs/performance.md): **reverse mode with
checkpointing** is the default (:data:`DEFAULT_MODE`).  :data:`REVERSE_COST` /
:data:`FORWARD_COST` hold the measured ratios that budgets in simulated steps charge a
value-and-gradient at (:class:`snakejax.search.problem.CostModel`;
``experiments/gradient_vs_annealing.py`` re-measures the ratio on its own compiled programs).

Kinks in the period: the tent basis interpolates the node values linearly in the phase
t/T, so at each simulated step the torque has a kink in T wherever that step's phase crosses
a node.  The objective is therefore only piecewise smooth in the period, with kinks every
~1e-4 s of T on a 0.2-s horizon (more often on longer ones): the derivative with respect to
T is exact between kinks but jumps by O(1) across them, and a period whose nodes fall on
sample times (e.g. T = 0.45 s at dt = 2 ms) sits exactly on one.  The weights enter the
torque linearly and have no such kinks.

Chaos: the rollouts are chaotic over the default 15-s, 3-cycle horizon (finite-time Lyapunov
exponents are measured by :mod:`snakejax.task.chaos`; see docs/results.md), so these gradients are *exact* derivatives
of a function that is smooth only on a scale that shrinks like e^(−λT); over ≤ 0.5 s they
match finite differences (``tests/test_gradients.py``), over the full horizon they are
enormous and uninformative.  ``experiments/gradient_vs_annealing.py`` measures where the
cross-over lies; :mod:`snakejax.search.smoothing` gives the smoothed alternative.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ..control.controller import ControllerLayout
from ..model.system import System
from ..physics import algebra as al
from ..task.objective import ObjectiveConfig, Outcome, rollout

MODES = ("reverse", "forward")
TARGETS = ("surrogate", "score", "speed", "distance")

DEFAULT_MODE = "reverse"
"""Gradient mode used when none is given; chosen by ``experiments/gradient_cost.py``."""

REVERSE_COST = 5.6
"""Measured cost of one reverse-mode (checkpointed) value-and-gradient, in forward passes
of the same rollout (median over the settings of ``experiments/gradient_cost.py``)."""

FORWARD_COST = 20.6
"""Measured cost of one forward-mode (28-tangent) value-and-gradient, in forward passes."""


def mode_cost(mode: str) -> float:
    """The measured cost of a value-and-gradient in ``mode``, in forward passes."""
    _check_mode(mode)
    return REVERSE_COST if mode == "reverse" else FORWARD_COST


def _check_mode(mode):
    if mode not in MODES:
        raise ValueError(f"gradient mode must be one of {MODES}, got {mode!r}")


def auto_checkpoint(n_steps: int) -> int:
    """Block length k ≈ √n that minimises the O(n/k + k) stored states."""
    if not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    return al.isqrt_steps(n_steps)


def value_and_grad(
    fn: Callable, theta: Float[ArrayLike, " P"], *, mode: str | None = None, has_aux: bool = False
):
    """Value and gradient of a scalar function of a flat vector.

    Args:
        fn: ``θ (P,) -> scalar`` (or ``-> (scalar, aux)`` with ``has_aux``).
        theta: (P,) point.
        mode: ``"reverse"`` (``jax.value_and_grad``) or ``"forward"`` (one ``jax.jvp`` per
            basis direction, vmapped; the primal is computed once).  Default
            :data:`DEFAULT_MODE`.
        has_aux: ``fn`` returns ``(value, aux)``.

    Returns:
        ``(value, grad)`` or, with ``has_aux``, ``((value, aux), grad)``; grad is (P,).
    """
    mode = DEFAULT_MODE if mode is None else mode
    _check_mode(mode)
    theta = jnp.asarray(theta)
    if theta.ndim != 1:
        raise ValueError(f"value_and_grad expects a flat (P,) parameter vector, got shape {theta.shape}")
    if mode == "reverse":
        return jax.value_and_grad(fn, has_aux=has_aux)(theta)
    basis = jnp.eye(theta.shape[0], dtype=theta.dtype)
    if has_aux:
        def one(v):
            value, tangent, aux = jax.jvp(fn, (theta,), (v,), has_aux=True)
            return value, tangent, aux

        value, grad, aux = jax.vmap(one, out_axes=(None, 0, None))(basis)
        return (value, aux), grad
    value, grad = jax.vmap(lambda v: jax.jvp(fn, (theta,), (v,)), out_axes=(None, 0))(basis)
    return value, grad


def objective(
    system: System,
    dt: Float[ArrayLike, ""],
    n_steps: int,
    layout: ControllerLayout | None = None,
    config: ObjectiveConfig | None = None,
    *,
    target: str = "surrogate",
    checkpoint_every: int | str | None = None,
) -> Callable[[Float[Array, " *batch P"]], tuple[Float[Array, " *batch"], Outcome]]:
    """The objective as a function ``θ (*batch, P) -> (value (*batch), Outcome)`` (for ``has_aux=True``).

    Args:
        system, dt, n_steps, layout, config: as :func:`snakejax.task.objective.rollout`.
        target: which :class:`~snakejax.task.objective.Outcome` field is the value: one of
            :data:`TARGETS` (``"surrogate"``, default, is the one to differentiate: ``score``
            jumps to 0 when the worm falls).
        checkpoint_every: ``None`` (store every step), an int k, or ``"auto"`` (k ≈ √n).
    """
    if target not in TARGETS:
        raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
    if checkpoint_every == "auto":
        checkpoint_every = auto_checkpoint(n_steps)
    elif checkpoint_every is not None and (not isinstance(checkpoint_every, (int, np.integer)) or checkpoint_every < 1):
        raise ValueError(f"checkpoint_every must be None, 'auto' or a positive integer, got {checkpoint_every!r}")

    def fn(theta):
        out = rollout(system, theta, dt, n_steps, layout=layout, config=config, checkpoint_every=checkpoint_every)
        return getattr(out, target), out

    return fn


def rollout_value_and_grad(
    system: System,
    theta: Float[ArrayLike, " *batch P"],
    dt: Float[ArrayLike, ""],
    n_steps: int,
    layout: ControllerLayout | None = None,
    config: ObjectiveConfig | None = None,
    *,
    target: str = "surrogate",
    mode: str | None = None,
    checkpoint_every: int | str | None = "auto",
) -> tuple[Outcome, Float[Array, " *batch P"]]:
    """Roll out controllers θ (*batch, P) and differentiate each one's outcome with respect to it.

    The candidates are independent lanes of one engine program, so one reverse sweep of the
    batch's summed target gives every candidate's own gradient, and forward mode pushes the
    P basis directions through every lane at once.  Traceable (and vmappable over
    ``system``'s leaves and ``dt``).

    Args:
        system, theta, dt, n_steps, layout, config: as :func:`snakejax.task.objective.rollout`.
        target: the differentiated :class:`~snakejax.task.objective.Outcome` field (default the
            smooth ``surrogate``; use ``GaitConfig(pause="pd", switching="smooth")`` so the
            whole rollout is smooth in θ).
        mode: ``"reverse"`` or ``"forward"`` (default :data:`DEFAULT_MODE`).
        checkpoint_every: reverse mode only (forward mode stores nothing): block length of
            the checkpointed backward pass; ``"auto"`` (default) is ≈ √n, ``None`` stores
            every step.

    Returns:
        ``(outcome, grad)``: the :class:`~snakejax.task.objective.Outcome` (*batch) and
        ``d outcome.<target> / dθ`` (*batch, P), in target units per parameter unit (weights
        are dimensionless, the period is in s).
    """
    mode = DEFAULT_MODE if mode is None else mode
    _check_mode(mode)
    fn = objective(
        system, dt, n_steps, layout, config, target=target,
        checkpoint_every=checkpoint_every if mode == "reverse" else None,
    )
    theta = jnp.asarray(theta, system.dtype)
    if mode == "reverse":
        def summed(th):
            value, out = fn(th)
            return jnp.sum(value), out

        (_, out), grad = jax.value_and_grad(summed, has_aux=True)(theta)
        return out, grad
    P = theta.shape[-1]

    def one(e):
        _, tangent, out = jax.jvp(fn, (theta,), (jnp.broadcast_to(e, theta.shape),), has_aux=True)
        return tangent, out

    tangents, out = jax.vmap(one, out_axes=(0, None))(jnp.eye(P, dtype=theta.dtype))
    return out, jnp.moveaxis(tangents, 0, -1)


# -- the fused kernel -------------------------------------------------------------------------

KERNEL_CHECKPOINT: int | None = None
"""Block length of the value-and-gradient kernel's checkpointed backward pass, or None: no
blocks, the forward pass tapes every step's start state (~280 values a step, streamed
through memory: 64 MiB a thread over the original's 15-s horizon) and nothing is computed
twice.  Measured (``experiments/benchmark.py --quick``): blocks of 16-64 steps cost one more
forward pass (5.4-5.9 forward passes in all); None costs 4.8-4.9."""

KERNEL_REMAT_STEPS = True
"""The gradient kernel re-linearises each step instead of taping its residuals
(``rollout(remat_steps=True)``): ~280 stored values a step instead of ~3,400 (measured: a
taped block of 32 steps overflows L2 and costs 8.9 forward passes)."""


@dataclasses.dataclass(frozen=True)
class KernelPair:
    """The rollout kernel and the value-and-gradient kernel of one objective on one ground,
    with the shared inputs (ground leaves, dt) they are called with.

    ``value(thetas)`` gives the :class:`~snakejax.task.objective.Outcome` (B,) and
    ``value_and_grad(thetas)`` gives ``(Outcome, d Outcome.<target> / dθ (B, P))``; both take
    (B, P) controllers (numpy on the host, or JAX arrays inside ``jit`` with ``ffi=True``).
    """

    value_kernel: object
    grad_kernel: object
    shared: tuple
    seed_of: object  # terrain whose seeds the lanes get
    n_steps: int
    checkpoint_every: int | None
    n_params: int
    dtype: object

    def _lanes(self, thetas, xp):
        from .fused import kernel_lanes, lane_seeds

        thetas = xp.asarray(thetas, self.dtype)
        if thetas.ndim != 2 or thetas.shape[1] != self.n_params:
            raise ValueError(f"thetas must have shape (B, {self.n_params}), got {thetas.shape}")
        return kernel_lanes(thetas, self.dtype, lane_seeds(self.seed_of, thetas.shape[0]), xp=xp)

    def value(self, thetas, *, ffi: bool = False):
        if ffi:
            return self.value_kernel.ffi(self._lanes(thetas, jnp), list(self.shared), self.n_steps)
        return self.value_kernel.numpy(self._lanes(thetas, np), [np.asarray(x) for x in self.shared], self.n_steps)

    def value_and_grad(self, thetas, *, ffi: bool = False):
        k = self.checkpoint_every
        n_blocks = self.n_steps if k is None else -(-self.n_steps // k)
        if ffi:
            return self.grad_kernel.ffi(self._lanes(thetas, jnp), list(self.shared), n_blocks)
        return self.grad_kernel.numpy(self._lanes(thetas, np), [np.asarray(x) for x in self.shared], n_blocks)


def kernel_pair(spec, layout, config, dtype, terrain, contact, dt, n_steps, *, target: str = "surrogate",
                checkpoint_every: int | None = KERNEL_CHECKPOINT) -> KernelPair:
    """Build (cached on disk) the two kernels of ``rollout(...).<target>`` on ``terrain``.

    Raises :class:`~snakejax.kernel.build.KernelUnavailable` or
    :class:`~snakejax.kernel.codegen.UnsupportedPrimitive` where the kernel cannot be built.
    """
    from . import fused

    if target not in TARGETS:
        raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
    if checkpoint_every is not None and (not isinstance(checkpoint_every, (int, np.integer)) or checkpoint_every < 1):
        raise ValueError(f"checkpoint_every must be None or a positive integer, got {checkpoint_every!r}")
    k = None if checkpoint_every is None else int(checkpoint_every)
    f = jnp.dtype(dtype)
    avals, leaves = fused.ground_avals_of(terrain, contact, f)
    value_kernel = fused.kernel_evaluator(spec, layout, config, f.name, avals)
    grad_kernel = fused.kernel_gradient(spec, layout, config, f.name, avals, target, k, KERNEL_REMAT_STEPS)
    return KernelPair(value_kernel, grad_kernel, tuple(leaves) + (jnp.asarray(dt, f),), terrain, int(n_steps),
                      k, layout.n_params, f)


def system_kernels(system: System, dt: float, n_steps: int, layout: ControllerLayout | None = None,
                   config: ObjectiveConfig | None = None, *, target: str = "surrogate",
                   engine: str = "auto") -> KernelPair | None:
    """The :class:`KernelPair` of ``rollout(system, ...)``, or None to stay on the JAX engine.

    None where ``engine == "jax"``, where the kernel is disabled or cannot be built (one
    warning), or where ``system`` is not the plain system of its spec, contact and terrain
    (e.g. a damping changed by hand: the kernel bakes the spec's own leaves in).
    ``engine="kernel"`` raises instead of falling back.
    """
    from .fused import kernel_or_fallback, kernel_wanted
    from .ground import ground_system

    if not kernel_wanted(engine):
        return None
    layout = ControllerLayout(n_muscles=system.spec.n_muscles) if layout is None else layout
    config = ObjectiveConfig() if config is None else config
    plain = ground_system(system.spec, system.contact, system.terrain, system.dtype)
    same = jax.tree_util.tree_structure(plain) == jax.tree_util.tree_structure(system) and all(
        np.array_equal(np.asarray(a), np.asarray(b))
        for a, b in zip(jax.tree_util.tree_leaves(plain), jax.tree_util.tree_leaves(system), strict=True))
    if not same:
        if engine == "kernel":
            raise ValueError("the kernel runs only the plain system of a spec, contact and terrain "
                             "(snakejax.engine.ground.ground_system); this one has other leaves")
        return None
    return kernel_or_fallback(engine, lambda: kernel_pair(system.spec, layout, config, system.dtype, system.terrain,
                                                          system.contact, dt, n_steps, target=target))


def kernel_objective(
    *,
    spec=None,
    layout: ControllerLayout | None = None,
    config: ObjectiveConfig | None = None,
    slope: float = 0.0,
    terrain=None,
    contact=None,
    dt: float | None = None,
    n_steps: int | None = None,
    dtype="float32",
    target: str = "surrogate",
    checkpoint_every: int | None = KERNEL_CHECKPOINT,
) -> Callable:
    """A batched, differentiable objective run by the fused CPU kernel (:mod:`snakejax.kernel`).

    Returns ``f(thetas (B, P)) -> (B,)`` values of ``Outcome.<target>``: the value comes from
    the rollout kernel, and ``jax.grad`` / ``jax.vjp`` of ``f`` (a ``jax.custom_vjp``) from
    the value-and-gradient kernel generated from ``jax.value_and_grad`` of the same
    rollout, so a gradient step costs one kernel call; ``f.value_and_grad(thetas)`` gives
    ``(values, grads)`` directly.  Arguments as :func:`snakejax.engine.evaluate.evaluate`; the
    ground, spec and config are fixed when ``f`` is made.  Raises
    :class:`~snakejax.kernel.build.KernelUnavailable` where the kernel cannot be built.
    """
    from ..model.spec import WormSpec
    from ..model.system import ContactParams
    from ..physics.simulate import DEFAULT_DT
    from . import inputs

    spec = WormSpec() if spec is None else spec
    terrain = inputs.resolve_terrain(terrain, slope)
    contact = ContactParams() if contact is None else contact
    spec, config, layout, f, dt, contact, n_steps, _ = inputs.prepare(
        spec, config, layout, dtype, DEFAULT_DT if dt is None else dt, slope, None, contact, n_steps, 64)
    pair = kernel_pair(spec, layout, config, f, terrain, contact, dt, n_steps, target=target,
                       checkpoint_every=checkpoint_every)

    def value_and_grad(thetas):
        out, grad = pair.value_and_grad(thetas, ffi=True)
        return getattr(out, target), grad

    @jax.custom_vjp
    def objective_fn(thetas):
        return getattr(pair.value(thetas, ffi=True), target)

    def bwd(grad, ct):
        return (ct[:, None] * grad,)

    objective_fn.defvjp(value_and_grad, bwd)
    objective_fn.value_and_grad = value_and_grad
    objective_fn.pair = pair
    return objective_fn


# -- measurement ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CostRecord:
    """One measured program (a batch of rollouts, or their value-and-gradient).

    Attributes:
        name: ``"value"``, ``"reverse"``, ``"reverse-checkpoint"`` or ``"forward"``.
        n_steps: simulated steps per rollout; batch: rollouts per call.
        checkpoint_every: block length of the checkpointed reverse pass (else None).
        seconds: median wall time of one call (s), after compilation.
        compile_seconds: lowering + compilation time (s).
        ratio: ``seconds`` / the value-only program's ``seconds`` (forward passes).
        temp_bytes: XLA's temporary buffer size for the program (bytes).
        peak_bytes: XLA's ``peak_memory_in_bytes``, where the backend reports one (else
            None); the CPU backend reports only a few KiB here, so compare ``temp_bytes``.
    """

    name: str
    n_steps: int
    batch: int
    checkpoint_every: int | None
    seconds: float
    compile_seconds: float
    ratio: float
    temp_bytes: int
    peak_bytes: int | None

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _timed(fn, args, repeats):
    t0 = time.perf_counter()
    batch = int(np.shape(args[0])[0])
    compiled = al.jit(fn, fast_math=al.fast_math_safe(batch)).lower(*args).compile()
    t_compile = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    mem = compiled.memory_analysis()
    temp = int(getattr(mem, "temp_size_in_bytes", 0) or 0) if mem is not None else 0
    peak = getattr(mem, "peak_memory_in_bytes", None) if mem is not None else None
    return float(np.median(times)), t_compile, temp, (int(peak) if peak else None)


def measure_cost(
    system: System,
    thetas: Float[ArrayLike, "B P"],
    dt: float,
    n_steps: int,
    layout: ControllerLayout | None = None,
    config: ObjectiveConfig | None = None,
    *,
    target: str = "surrogate",
    checkpoint_every: int | str = "auto",
    programs: tuple[str, ...] = ("value", "reverse", "reverse-checkpoint", "forward"),
    repeats: int = 3,
) -> list[CostRecord]:
    """Time and size the value-only and the value-and-gradient programs on a batch.

    Each program runs the B candidates in ``thetas`` as one batch of the engine, compiled
    with fast math where :func:`~snakejax.physics.algebra.fast_math_safe` allows; the
    value-only program is always measured first and is the unit of ``ratio``.

    Returns:
        One :class:`CostRecord` per program, in the order of ``programs``.
    """
    known = ("value", "reverse", "reverse-checkpoint", "forward")
    for p in programs:
        if p not in known:
            raise ValueError(f"unknown program {p!r}; choose from {known}")
    if not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be a positive integer, got {repeats!r}")
    thetas = jnp.asarray(thetas, system.dtype)
    if thetas.ndim != 2:
        raise ValueError(f"thetas must have shape (B, P), got {thetas.shape}")
    k = auto_checkpoint(n_steps) if checkpoint_every == "auto" else int(checkpoint_every)

    def value(th):
        return getattr(rollout(system, th, dt, n_steps, layout, config), target)

    def grad(mode, ck):
        def f(th):
            return rollout_value_and_grad(
                system, th, dt, n_steps, layout, config, target=target, mode=mode, checkpoint_every=ck
            )[1]

        return f

    builders = {
        "value": (value, None),
        "reverse": (grad("reverse", None), None),
        "reverse-checkpoint": (grad("reverse", k), k),
        "forward": (grad("forward", None), None),
    }
    order = ["value"] + [p for p in programs if p != "value"]
    measured = {}
    for name in order:
        fn, ck = builders[name]
        measured[name] = (_timed(fn, (thetas,), repeats), ck)
    base = measured["value"][0][0]
    records = []
    for name in programs:
        (sec, comp, temp, peak), ck = measured[name]
        records.append(
            CostRecord(
                name=name,
                n_steps=int(n_steps),
                batch=int(thetas.shape[0]),
                checkpoint_every=ck,
                seconds=sec,
                compile_seconds=comp,
                ratio=sec / base,
                temp_bytes=temp,
                peak_bytes=peak,
            )
        )
    return records
