"""What a search solves and what it spends: :class:`Problem`, :class:`CostModel`, :class:`Result`.

A :class:`Problem` is a loss over a box ``[lower, upper]`` (for the worm, :func:`worm_problem`:
minus the objective over the controller box).  Budgets are counted in **simulated steps**
through a :class:`CostModel`: an evaluation of the loss costs ``value_steps`` (one rollout),
a value-and-gradient ``gradient_factor`` times that, and a smoothed loss of n samples n of
either.  Every optimizer of :mod:`snakejax.search.optimize` returns a :class:`Result`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from ..engine import gradients
from . import smoothing


@dataclasses.dataclass(frozen=True)
class CostModel:
    """How evaluations are charged against a budget in simulated steps.

    Attributes:
        value_steps: simulated steps per evaluation of the loss (one rollout's ``n_steps``).
        gradient_factor: a value-and-gradient costs this many evaluations (forward passes).
    """

    value_steps: float
    gradient_factor: float = gradients.REVERSE_COST

    def __post_init__(self):
        for name in ("value_steps", "gradient_factor"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"CostModel.{name} must be a positive finite number, got {v!r}")

    def value(self, n=1):
        """Steps charged for n loss evaluations."""
        return n * self.value_steps

    def gradient(self, n=1):
        """Steps charged for n value-and-gradient evaluations."""
        return n * self.gradient_factor * self.value_steps


class Problem(eqx.Module):
    """Minimise ``loss(x, args)`` over the box ``lower ≤ x ≤ upper``.

    Attributes:
        loss: ``(x (P,), args) -> ()``; ``args`` is one start's slice of the wrapper's
            ``args`` (or None).  Must be JAX-differentiable for the gradient wrappers.
        lower, upper: (P,) finite box bounds, lower < upper.
        cost: the :class:`CostModel`.
        samples: rollouts behind one call of ``loss`` (n for a smoothed loss, else 1).
        mode: how the gradient wrappers differentiate ``loss``: ``"reverse"`` or
            ``"forward"`` (:func:`snakejax.engine.gradients.value_and_grad`).
    """

    loss: Callable = eqx.field(static=True)
    lower: Float[Array, " P"]
    upper: Float[Array, " P"]
    cost: CostModel = eqx.field(static=True)
    samples: int = eqx.field(static=True, default=1)
    mode: str = eqx.field(static=True, default=gradients.DEFAULT_MODE)

    def __check_init__(self):
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        if lo.ndim != 1 or lo.shape != hi.shape:
            raise ValueError(f"Problem bounds must be (P,) vectors of one shape, got {lo.shape} and {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ValueError("Problem bounds must be finite with lower < upper in every coordinate")
        if not isinstance(self.samples, int) or self.samples < 1:
            raise ValueError(f"Problem.samples must be a positive integer, got {self.samples!r}")
        if self.mode not in gradients.MODES:
            raise ValueError(f"Problem.mode must be one of {gradients.MODES}, got {self.mode!r}")

    @property
    def dim(self) -> int:
        return int(self.lower.shape[0])

    def value_cost(self, n=1):
        return self.cost.value(n) * self.samples

    def gradient_cost(self, n=1):
        return self.cost.gradient(n) * self.samples

    def value_and_grad(self, x, args):
        """``(loss, dloss/dx)`` at x, in the problem's gradient mode."""
        return gradients.value_and_grad(lambda y: self.loss(y, args), x, mode=self.mode)

    def project(self, x):
        return jnp.clip(x, self.lower.astype(x.dtype), self.upper.astype(x.dtype))

    def from_unconstrained(self, z):
        lo, hi = self.lower.astype(z.dtype), self.upper.astype(z.dtype)
        return lo + (hi - lo) * jax.nn.sigmoid(z)

    def to_unconstrained(self, x, eps=1e-6):
        lo, hi = self.lower.astype(x.dtype), self.upper.astype(x.dtype)
        u = jnp.clip((x - lo) / (hi - lo), eps, 1 - eps)
        return jnp.log(u) - jnp.log1p(-u)

    def sample(self, key, n: int, dtype=None):
        """n uniform random points in the box, (n, P) — the multi-start starting points."""
        dtype = self.lower.dtype if dtype is None else dtype
        u = jax.random.uniform(key, (n, self.dim), dtype)
        return self.lower.astype(dtype) + (self.upper - self.lower).astype(dtype) * u


def smoothed_problem(
    problem: Problem, eps: Float[ArrayLike, "n P"], sigma: float, scale: Float[ArrayLike, " P"] | None = None
) -> Problem:
    """The sample-average smoothed loss ``x ↦ mean_i loss(Π(x + σ s⊙ε_i))`` for fixed noise.

    ``s`` defaults to the box sides (σ is then a fraction of each range) and Π clips onto
    the box.  Differentiating it gives the first-order estimator of ∇F_σ; it costs
    ``n`` rollouts per call (``Problem.samples``).
    """
    eps = jnp.asarray(eps)
    if eps.ndim != 2 or eps.shape[1] != problem.dim:
        raise ValueError(f"noise must have shape (n, {problem.dim}), got {eps.shape}")
    if not (math.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma must be positive, got {sigma!r}")
    scale = (problem.upper - problem.lower) if scale is None else jnp.asarray(scale)
    base = problem.loss

    def loss(x, args):
        return smoothing.smoothed(lambda y: base(problem.project(y), args), eps.astype(x.dtype), sigma, scale.astype(x.dtype))(x)

    return Problem(loss=loss, lower=problem.lower, upper=problem.upper, cost=problem.cost,
                   samples=problem.samples * eps.shape[0], mode=problem.mode)


class Result(eqx.Module):
    """What every wrapper returns (leading axis S: one entry per start).

    Attributes:
        method: the wrapper and its solver, e.g. ``"optimistix-bfgs"``.
        params: (S, P) the solution the library returned, inside the box.
        loss: (S,) the loss there (for ask/tell methods: the best evaluated loss).
        sim_steps: (S,) simulated steps charged (see :class:`CostModel`).
        n_values: (S,) loss evaluations; n_gradients: (S,) value-and-gradient evaluations
            (each counted once per sample of a smoothed loss).
        iterations: (S,) iterations of the library's loop.
        wall_time: seconds for the whole call (all starts together, compilation included).
    """

    method: str = eqx.field(static=True)
    params: Float[Array, "S P"]
    loss: Float[Array, " S"]
    sim_steps: Float[Array, " S"]
    n_values: Int[Array, " S"]
    n_gradients: Int[Array, " S"]
    iterations: Int[Array, " S"]
    wall_time: float = eqx.field(static=True)


def _result(method, problem, params, loss, n_values, n_gradients, iterations, t0):
    nv = jnp.asarray(n_values) * problem.samples
    ng = jnp.asarray(n_gradients) * problem.samples
    steps = nv * problem.cost.value_steps + ng * problem.cost.gradient_factor * problem.cost.value_steps
    S = params.shape[0]
    b = lambda a, d: jnp.broadcast_to(jnp.asarray(a, d), (S,))  # noqa: E731
    return Result(
        method=method,
        params=problem.project(params),
        loss=jnp.asarray(loss),
        sim_steps=b(steps, jnp.float64 if jax.config.jax_enable_x64 else jnp.float32),
        n_values=b(nv, jnp.int32),
        n_gradients=b(ng, jnp.int32),
        iterations=b(iterations, jnp.int32),
        wall_time=time.perf_counter() - t0,
    )


def _check_starts(problem, x0):
    x0 = jnp.asarray(x0)
    if x0.ndim != 2 or x0.shape[1] != problem.dim:
        raise ValueError(f"starts must have shape (S, {problem.dim}), got {x0.shape}")
    lo, hi = np.asarray(problem.lower), np.asarray(problem.upper)
    xs = np.asarray(x0)
    if not np.all(np.isfinite(xs)):
        raise ValueError("starts contain NaN or inf")
    if np.any(xs < lo) or np.any(xs > hi):
        raise ValueError("starts must lie inside the problem's box")
    return x0


def _check_budget(budget, unit, what, overhead=0.0):
    """Iterations of cost ``unit`` that ``budget`` pays for after ``overhead`` (steps)."""
    if not (isinstance(budget, (int, float, np.integer, np.floating)) and math.isfinite(budget) and budget > 0):
        raise ValueError(f"budget must be a positive number of simulated steps, got {budget!r}")
    n = int((budget - overhead) // unit)
    if n < 1:
        raise ValueError(
            f"budget of {budget:g} simulated steps does not pay for one {what} ({unit:g} steps"
            + (f" after {overhead:g} for the final evaluation)" if overhead else ")")
        )
    return n


def _args_axis(args):
    return None if args is None else 0


def _map_args(fn, args, *xs):
    """vmap ``fn(*xs, args)`` over the starts (args batched or None)."""
    return jax.vmap(fn, in_axes=(0,) * len(xs) + (_args_axis(args),))(*xs, args)




# -- the worm --------------------------------------------------------------------------------


def worm_problem(
    system,
    dt: float,
    n_steps: int,
    layout=None,
    config=None,
    *,
    target: str = "surrogate",
    mode: str | None = None,
    checkpoint_every="auto",
    gradient_factor: float | None = None,
) -> Problem:
    """The worm as a :class:`Problem`: loss = −``target`` of :func:`snakejax.task.objective.rollout`
    over the controller box (``args`` unused).

    Pure JAX: every wrapper compiles the rollout into its own program (tens of seconds
    each on a CPU); ``experiments/gradient_vs_annealing.py`` uses a host-side evaluator
    compiled once instead (:mod:`snakejax.search.ledger`).
    """
    from ..control.controller import ControllerLayout

    layout = ControllerLayout(n_muscles=system.spec.n_muscles) if layout is None else layout
    mode = gradients.DEFAULT_MODE if mode is None else mode
    fn = gradients.objective(system, dt, n_steps, layout, config, target=target,
                             checkpoint_every=checkpoint_every if mode == "reverse" else None)
    lo, hi = layout.bounds()
    f = system.dtype
    factor = gradients.mode_cost(mode) if gradient_factor is None else gradient_factor
    return Problem(loss=lambda x, a: -fn(x)[0], lower=jnp.asarray(lo, f), upper=jnp.asarray(hi, f),
                   cost=CostModel(value_steps=float(n_steps), gradient_factor=factor), mode=mode)
