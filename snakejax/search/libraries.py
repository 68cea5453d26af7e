"""The gradient optimizers of optimistix, jaxopt and optax on a :class:`~snakejax.search.problem.Problem`.

Each wrapper minimises the problem's loss over its box from S starts at once (the library call
is ``jax.vmap``-ed over the starts), stops when its budget in simulated steps
(:class:`~snakejax.search.problem.CostModel`) is spent, and returns a
:class:`~snakejax.search.problem.Result`; :func:`snakejax.search.optimize.minimise` runs them by
name.

* :func:`optimistix_minimise` — ``optx.minimise`` with ``optx.BFGS``, ``optx.NonlinearCG`` or
  ``optx.GradientDescent``.  These solvers are unconstrained, so they search z ∈ R^P with
  ``x = lower + (upper − lower)·sigmoid(z)`` (the reparametrisation of
  :meth:`snakejax.ControllerLayout.from_unconstrained`).  Every iterate is then a valid
  controller, but a bound is reached only asymptotically and a coordinate that starts near one
  bound with its optimum at the other moves slowly (sigmoid' ≈ 0.006 at x = 0.994).
* :func:`jaxopt_lbfgsb` — ``jaxopt.LBFGSB`` with native box bounds, stepped until the budget is
  spent; :func:`jaxopt_projected_gradient` — ``jaxopt.ProjectedGradient`` onto the box.  jaxopt
  is no longer maintained (its authors point to optax and optimistix), but L-BFGS-B has no
  counterpart in those yet, so it is used as is.
* :func:`optax_adam` — projected Adam in the box, on the loss's gradient or on a smoothed
  gradient estimated from fresh noise every step (:mod:`snakejax.search.smoothing`).

The loss may be any JAX-differentiable function ``loss(x, args)`` where ``args`` is a
per-start pytree (leading axis S) or None.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float, PRNGKeyArray

from ..engine import gradients
from . import smoothing
from .problem import Problem, Result, _args_axis, _check_budget, _check_starts, _map_args, _result

OPTIMISTIX_SOLVERS = ("bfgs", "ncg", "gd")
"""The optimistix solvers :func:`optimistix_minimise` names."""

ESTIMATORS = ("first_order", "zeroth_order")
"""The smoothed-gradient estimators of :func:`optax_adam`."""


# -- optimistix -------------------------------------------------------------------------------


def _optimistix_solver(solver, learning_rate, rtol, atol):
    import optimistix as optx

    if not isinstance(solver, str):
        return solver, type(solver).__name__.lower()
    if solver == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol), "bfgs"
    if solver == "ncg":
        return optx.NonlinearCG(rtol=rtol, atol=atol), "ncg"
    if solver == "gd":
        return optx.GradientDescent(learning_rate=learning_rate, rtol=rtol, atol=atol), "gd"
    raise ValueError(f"optimistix solver must be one of {OPTIMISTIX_SOLVERS} or an optx.AbstractMinimiser, got {solver!r}")


def optimistix_minimise(
    problem: Problem,
    x0: Float[ArrayLike, "S P"],
    budget: float,
    solver="bfgs",
    *,
    args: Any = None,
    learning_rate: float = 1.0,
    rtol: float = 1e-8,
    atol: float = 1e-8,
) -> Result:
    """``optx.minimise`` on the sigmoid reparametrisation, from each start (vmapped).

    Args:
        problem: the loss and box.
        x0: (S, P) starts inside the box.
        budget: simulated steps per start; ``max_steps`` is the number of
            value-and-gradients it pays for (optimistix linearises the loss once per step,
            accepted or not).
        solver: ``"bfgs"`` (``optx.BFGS``, backtracking Armijo line search),
            ``"ncg"`` (``optx.NonlinearCG``, Polak-Ribière), ``"gd"``
            (``optx.GradientDescent`` with the fixed ``learning_rate`` in z units), or any
            ``optx.AbstractMinimiser``.
        args: per-start pytree passed to the loss (leading axis S), or None.
        rtol, atol: the solver's Cauchy termination tolerances.

    The returned loss is re-evaluated at the solution (one more evaluation, charged).
    """
    import optimistix as optx

    t0 = time.perf_counter()
    x0 = _check_starts(problem, x0)
    opt, name = _optimistix_solver(solver, learning_rate, rtol, atol)
    max_steps = _check_budget(budget, problem.gradient_cost(), "value-and-gradient", problem.value_cost())
    options = {"autodiff_mode": "bwd" if problem.mode == "reverse" else "fwd"}

    def fn(z, a):
        return problem.loss(problem.from_unconstrained(z), a)

    def one(x, a):
        sol = optx.minimise(fn, opt, problem.to_unconstrained(x), args=a, options=options, max_steps=max_steps, throw=False)
        x_final = problem.from_unconstrained(sol.value)
        return x_final, problem.loss(x_final, a), sol.stats["num_steps"]

    x, loss, steps = jax.jit(lambda x, a: _map_args(one, a, x))(x0, args)
    return _result(f"optimistix-{name}", problem, x, loss, 1, steps, steps, t0)


# -- jaxopt -------------------------------------------------------------------------------


def jaxopt_lbfgsb(
    problem: Problem,
    x0: Float[ArrayLike, "S P"],
    budget: float,
    *,
    args: Any = None,
    history_size: int = 10,
    maxls: int = 20,
    max_stepsize: float = 1.0,
    vmap_starts: bool = True,
    spent: Callable[[], np.ndarray] | None = None,
) -> Result:
    """``jaxopt.LBFGSB`` with the problem's box bounds, stepped (``init_state`` / ``update``)
    until the budget is spent.

    A start keeps stepping while one more value-and-gradient fits its budget; the last
    line search may overrun it (up to ``maxls`` evaluations).  jaxopt is unmaintained (see
    the module doc), still the library here with native box constraints.

    Args:
        vmap_starts: step all starts in one vmapped program (default).  Under ``vmap`` the
            zoom line search's ``lax.cond`` branches become ``select``s, so *both* branches
            evaluate the loss: the batch computes several times more rollouts than jaxopt
            counts (measured: 1.5–6×).  ``False`` steps the starts one after another, so
            what is computed is what the algorithm asks for.
        spent: optional ``() -> (S,)`` simulated steps each start has been charged so far
            (e.g. from a :class:`snakejax.search.ledger.Ledger`); default jaxopt's own counters
            (``max(num_fun_eval, num_grad_eval)`` value-and-gradients, which count an
            evaluation the compiler shares between value and gradient twice).
    """
    import jaxopt

    t0 = time.perf_counter()
    x0 = _check_starts(problem, x0)
    _check_budget(budget, problem.gradient_cost(), "value-and-gradient")
    bounds = (problem.lower.astype(x0.dtype), problem.upper.astype(x0.dtype))
    solver = jaxopt.LBFGSB(fun=lambda x, a: problem.value_and_grad(x, a), value_and_grad=True, maxiter=1 << 30,
                           tol=0.0, history_size=history_size, maxls=maxls, max_stepsize=max_stepsize, jit=True)
    per_grad = problem.gradient_cost()
    S = x0.shape[0]

    def own_count(st):
        return np.maximum(np.asarray(st.num_grad_eval), np.asarray(st.num_fun_eval))

    if vmap_starts:
        init = jax.jit(lambda x, a: _map_args(lambda xx, aa: solver.init_state(xx, bounds, aa), a, x))

        def upd(x, state, active, a):
            def one(xx, st, act, aa):
                new = solver.update(xx, st, bounds, aa)
                return jax.tree_util.tree_map(lambda n, o: jnp.where(act, n, o), (new.params, new.state), (xx, st))

            return jax.vmap(one, in_axes=(0, 0, 0, _args_axis(args)))(x, state, active, a)

        upd = jax.jit(upd)
        state = init(x0, args)
        x = x0
        iters = np.zeros(S, np.int32)
        while True:
            used = spent() if spent is not None else own_count(state) * per_grad
            active = np.asarray(used) + per_grad <= budget
            if not active.any():
                break
            x, state = upd(x, state, jnp.asarray(active), args)
            iters += active
        return _result("jaxopt-lbfgsb", problem, x, state.value, 0, own_count(state), iters, t0)

    init1 = jax.jit(lambda x, a: solver.init_state(x, bounds, a))
    upd1 = jax.jit(lambda x, st, a: tuple(solver.update(x, st, bounds, a)))
    xs, values, counts, iters = [], [], [], []
    for s in range(S):
        a = None if args is None else jax.tree_util.tree_map(lambda v, s=s: v[s], args)
        st = init1(x0[s], a)
        x, it = x0[s], 0
        while True:
            used = spent()[s] if spent is not None else own_count(st) * per_grad
            if used + per_grad > budget:
                break
            x, st = upd1(x, st, a)
            it += 1
        xs.append(x), values.append(st.value), counts.append(own_count(st)), iters.append(it)
    return _result("jaxopt-lbfgsb", problem, jnp.stack(xs), jnp.stack(values), 0, np.asarray(counts), np.asarray(iters), t0)


def jaxopt_projected_gradient(
    problem: Problem,
    x0: Float[ArrayLike, "S P"],
    budget: float,
    *,
    args: Any = None,
    stepsize: float = 0.1,
    acceleration: bool = False,
) -> Result:
    """``jaxopt.ProjectedGradient`` onto the box (``jaxopt.projection.projection_box``).

    A fixed ``stepsize`` (in x units per unit of gradient): one value-and-gradient per
    iteration, so ``maxiter`` is what the budget pays for (minus one evaluation to report
    the final loss).  ``acceleration=True`` gives FISTA momentum.
    """
    import jaxopt
    from jaxopt.projection import projection_box

    t0 = time.perf_counter()
    x0 = _check_starts(problem, x0)
    if not (math.isfinite(stepsize) and stepsize > 0):
        raise ValueError(f"stepsize must be positive (the budget needs one evaluation per iteration), got {stepsize!r}")
    n_iter = _check_budget(budget, problem.gradient_cost(), "value-and-gradient", problem.value_cost())
    bounds = (problem.lower.astype(x0.dtype), problem.upper.astype(x0.dtype))
    solver = jaxopt.ProjectedGradient(fun=lambda x, a: problem.value_and_grad(x, a), value_and_grad=True,
                                      projection=projection_box, stepsize=stepsize, maxiter=n_iter, tol=0.0,
                                      acceleration=acceleration, jit=True, implicit_diff=False)

    def one(x, a):
        sol = solver.run(x, bounds, a)
        return sol.params, problem.loss(sol.params, a), sol.state.iter_num

    x, loss, iters = jax.jit(lambda x, a: _map_args(one, a, x))(x0, args)
    return _result("jaxopt-projected-gradient", problem, x, loss, 1, iters, iters, t0)


# -- optax ------------------------------------------------------------------------------------


def optax_adam(
    problem: Problem,
    x0: Float[ArrayLike, "S P"],
    budget: float,
    *,
    key: PRNGKeyArray | None = None,
    args: Any = None,
    learning_rate: float = 0.02,
    estimator: str | None = None,
    sigma: float = 0.02,
    n_samples: int = 8,
    antithetic: bool = True,
) -> Result:
    """Projected Adam (``optax.adam`` then ``optax.projections.projection_box``) in the box.

    Args:
        estimator: ``None`` — the loss's own gradient; ``"first_order"`` — average of
            ``n_samples`` per-sample gradients at ``x + σ s⊙ε`` (fresh ε every step);
            ``"zeroth_order"`` — the Gaussian estimator from ``n_samples`` values
            (antithetic pairs by default).  ``s`` is the box side, σ a fraction of it; the
            perturbed points are clipped onto the box.
        key: PRNG key for the noise (needed with an estimator); per start it is folded
            with the start index, per step with the step index.
        learning_rate: Adam step size (x units).

    Per iteration the budget is charged 1 value-and-gradient, ``n_samples`` of them, or
    ``n_samples`` values; the final loss is re-evaluated (one value, charged).
    """
    import optax

    t0 = time.perf_counter()
    x0 = _check_starts(problem, x0)
    if estimator is not None and estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be None or one of {ESTIMATORS}, got {estimator!r}")
    if estimator is not None:
        if key is None:
            raise ValueError("optax_adam with a smoothing estimator needs a PRNG key")
        if not (math.isfinite(sigma) and sigma > 0):
            raise ValueError(f"sigma must be positive, got {sigma!r}")
        if not isinstance(n_samples, int) or n_samples < 2 or (antithetic and n_samples % 2):
            raise ValueError(f"n_samples must be an integer >= 2 (even with antithetic pairs), got {n_samples!r}")
    per_iter = {
        None: problem.gradient_cost(),
        "first_order": problem.gradient_cost(n_samples),
        "zeroth_order": problem.value_cost(n_samples),
    }[estimator]
    n_iter = _check_budget(budget, per_iter, "iteration", problem.value_cost())
    opt = optax.adam(learning_rate)
    S = x0.shape[0]
    keys = jax.random.split(jax.random.PRNGKey(0) if key is None else key, S)
    scale = problem.upper - problem.lower

    def grad_at(x, a, k):
        if estimator is None:
            return problem.value_and_grad(x, a)[1]
        f = lambda y: problem.loss(problem.project(y), a)  # noqa: E731
        eps = smoothing.perturbations(k, n_samples, problem.dim, antithetic=antithetic or estimator == "first_order",
                                      dtype=x.dtype)
        if estimator == "first_order":
            vg = lambda y: gradients.value_and_grad(f, y, mode=problem.mode)  # noqa: E731
            return smoothing.first_order(None, x, eps, sigma, scale.astype(x.dtype), value_and_grad=vg).grad
        return smoothing.zeroth_order(f, x, eps, sigma, scale.astype(x.dtype), antithetic=antithetic).grad

    def one(x, k, a):
        def body(carry, i):
            x, st = carry
            g = grad_at(x, a, jax.random.fold_in(k, i))
            upd, st = opt.update(g, st, x)
            x = optax.projections.projection_box(optax.apply_updates(x, upd), problem.lower.astype(x.dtype),
                                                 problem.upper.astype(x.dtype))
            return (x, st), None

        (x, _), _ = jax.lax.scan(body, (x, opt.init(x)), jnp.arange(n_iter))
        return x, problem.loss(x, a)

    x, loss = jax.jit(lambda x, k, a: jax.vmap(one, in_axes=(0, 0, _args_axis(a)))(x, k, a))(x0, keys, args)
    n_vals = 1 + (n_iter * n_samples if estimator == "zeroth_order" else 0)
    n_grads = {None: n_iter, "first_order": n_iter * n_samples, "zeroth_order": 0}[estimator]
    name = "optax-adam" + ("" if estimator is None else f"-{estimator.replace('_', '-')}")
    return _result(name, problem, x, loss, n_vals, n_grads, n_iter, t0)
