"""The optimizer study's one entry point, :func:`minimise`, over the table of methods :data:`METHODS`.

Every method minimises a :class:`~snakejax.search.problem.Problem` — a loss over a box
``[lower, upper]`` (for the worm: minus the objective over the controller box,
:func:`~snakejax.search.problem.worm_problem`) — from S starts at once (multi-start: the
library call is ``jax.vmap``-ed over the starts), stops when its budget in **simulated
steps** is spent, and returns a :class:`~snakejax.search.problem.Result`
(``minimise(problem, "bfgs", budget, key=key, n_starts=8)``).  The budget is charged by a
:class:`CostModel`: an evaluation of the loss costs ``value_steps`` simulated steps (one
rollout), a value-and-gradient costs ``gradient_factor`` times that (the backward pass at its
measured cost, :data:`snakejax.engine.gradients.REVERSE_COST`), and a smoothed loss of n samples
costs n of either.

================================  ===============================================  ==========
wrapper                           library call                                     domain
================================  ===============================================  ==========
:func:`optimistix_minimise`       ``optx.minimise`` with ``optx.BFGS``,            sigmoid
                                  ``optx.NonlinearCG``, ``optx.GradientDescent``   (unconstr.)
:func:`jaxopt_lbfgsb`             ``jaxopt.LBFGSB`` (``init_state`` / ``update``)  box
:func:`jaxopt_projected_gradient` ``jaxopt.ProjectedGradient`` + ``projection_box``  box
:func:`optax_adam`                ``optax.adam`` + ``optax.projections``           box
                                  (raw, or smoothed with either estimator)
:func:`evosax_es`                 ``evosax.algorithms.CMA_ES`` / ``Open_ES``       box (clip)
                                  through the ask/tell adapter (optional:
                                  ``pip install snakejax[evo]``)
:func:`annealing`                 :mod:`snakejax.search.anneal` (the original's restart   box
                                  annealing, Metropolis chains)
:func:`anneal_then_polish`        annealing, then any gradient wrapper from the    box
                                  best point found
================================  ===============================================  ==========

The gradient wrappers are in :mod:`snakejax.search.libraries`, the annealing and evolution
ones in :mod:`snakejax.search.zeroth_order`; every one of them is importable from here.

Smoothed objectives (:mod:`snakejax.search.smoothing`): :func:`smoothed_problem` turns a problem
into the sample-average approximation of F_σ with fixed noise (deterministic, so line
searches stay consistent; it costs n samples per call), for the deterministic optimizers;
:func:`optax_adam` can instead draw fresh noise every step and use the first- or the
zeroth-order estimator.

All wrappers are jit-compiled per call (a Python loop of jitted steps where the budget
must be checked between iterations); the loss may be any JAX-differentiable function
``loss(x, args)`` where ``args`` is a per-start pytree (leading axis S) or None.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import numpy as np
from jaxtyping import ArrayLike, Float, PRNGKeyArray

from . import anneal as anneal
from . import smoothing as smoothing
from .libraries import ESTIMATORS as ESTIMATORS
from .libraries import OPTIMISTIX_SOLVERS as OPTIMISTIX_SOLVERS
from .libraries import jaxopt_lbfgsb as jaxopt_lbfgsb
from .libraries import jaxopt_projected_gradient as jaxopt_projected_gradient
from .libraries import optax_adam as optax_adam
from .libraries import optimistix_minimise as optimistix_minimise
from .problem import CostModel as CostModel
from .problem import Problem as Problem
from .problem import Result as Result
from .problem import smoothed_problem as smoothed_problem
from .problem import worm_problem as worm_problem
from .zeroth_order import EVOSAX_STRATEGIES as EVOSAX_STRATEGIES
from .zeroth_order import anneal_then_polish as anneal_then_polish
from .zeroth_order import annealing as annealing
from .zeroth_order import evosax_available as evosax_available
from .zeroth_order import evosax_es as evosax_es

# -- one entry point ----------------------------------------------------------------------------

METHODS: dict[str, tuple[Callable[..., Result], dict]] = {
    "bfgs": (optimistix_minimise, dict(solver="bfgs")),
    "ncg": (optimistix_minimise, dict(solver="ncg")),
    "gd": (optimistix_minimise, dict(solver="gd")),
    "lbfgsb": (jaxopt_lbfgsb, {}),
    "projected-gradient": (jaxopt_projected_gradient, {}),
    "adam": (optax_adam, {}),
    "cma-es": (evosax_es, dict(strategy="cma_es")),
    "open-es": (evosax_es, dict(strategy="open_es")),
    **{f"anneal-{name}": (annealing, dict(strategy=name))  # the annealing strategies of anneal.STRATEGIES
       for name in anneal.STRATEGIES if name not in anneal.EVOLUTION_STRATEGIES},
    "hybrid": (anneal_then_polish, {}),
}
"""Every optimizer by name: ``name → (wrapper, fixed options)`` (the one table of methods)."""

_KEYED = (annealing, anneal_then_polish)  # draw their own starts from per-run keys
_NEEDS_KEY = (evosax_es,)  # start from x0 and also need a key


def minimise(
    problem: Problem,
    method: str,
    budget: float,
    *,
    x0: Float[ArrayLike, "S P"] | None = None,
    key: PRNGKeyArray | None = None,
    n_starts: int | None = None,
    args: Any = None,
    **options,
) -> Result:
    """Minimise ``problem`` with the named ``method`` of :data:`METHODS` on ``budget``
    simulated steps per start (in the style of ``optimistix.minimise(fn, solver, y0, ...)``).

    Args:
        problem: the loss over its box.
        method: a key of :data:`METHODS`.
        budget: simulated steps per start (:class:`CostModel`).
        x0: (S, P) starts for the methods that take them; default: ``n_starts`` uniform
            points of the box drawn from ``key``.
        key: PRNG key for default starts, for the annealing runs (one per start) and for
            the stochastic methods.
        n_starts: number of runs when ``x0`` is not given (default 1).
        args: per-start pytree passed to the loss (leading axis S) or None.
        **options: the wrapper's own keyword options (e.g. ``learning_rate``, ``config``).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose from {sorted(METHODS)}")
    fn, fixed = METHODS[method]
    if x0 is not None and n_starts is not None and int(np.shape(x0)[0]) != int(n_starts):
        raise ValueError(f"x0 holds {np.shape(x0)[0]} starts but n_starts={n_starts}")
    S = int(np.shape(x0)[0]) if x0 is not None else (1 if n_starts is None else int(n_starts))
    if S < 1:
        raise ValueError(f"n_starts must be a positive integer, got {n_starts!r}")
    needs_key = fn in _KEYED or fn in _NEEDS_KEY or (x0 is None)
    if needs_key and key is None:
        raise ValueError(f"method {method!r} needs a PRNG key (key=...) to draw its starts or noise")
    opts = {**fixed, **options}
    if fn in _KEYED:
        if x0 is not None:
            raise ValueError(f"method {method!r} draws its own starts; pass key and n_starts, not x0")
        return fn(problem, jax.random.split(key, S), budget, args=args, **opts)
    k_start, k_run = jax.random.split(key) if key is not None else (None, None)
    if x0 is None:
        x0 = problem.sample(k_start, S)
    if fn in _NEEDS_KEY:
        opts.setdefault("key", k_run)
    elif fn is optax_adam and k_run is not None:
        opts.setdefault("key", k_run)
    return fn(problem, x0, budget, args=args, **opts)
