"""Optimizers through the libraries' own public APIs, on a common budget in simulated steps.

Every wrapper minimises a :class:`~snakejax.search.problem.Problem` — a loss over a box
``[lower, upper]`` (for the worm: minus the objective over the controller box,
:func:`~snakejax.search.problem.worm_problem`) — from S starts at once (multi-start: the
library call is ``jax.vmap``-ed over the starts), stops when its budget in **simulated
steps** is spent, and returns a :class:`~snakejax.search.problem.Result`.  :func:`minimise`
is the one entry point over the table :data:`METHODS`
(``minimise(problem, "bfgs", budget, key=key, n_starts=8)``).  The budget is charged
by a :class:`CostModel`: an evaluation of the loss costs ``value_steps`` simulated steps (one
rollout), a value-and-gradient costs ``gradient_factor`` times that (the backward pass at its
measured cost, :data:`snakejax.task.gradients.REVERSE_COST`), and a smoothed loss of n samples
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
                                  (optional: ``pip install snakejax[evo]``)
:func:`annealing`                 :mod:`snakejax.search.anneal` (the original's restart   box
                                  annealing, Metropolis chains)
:func:`anneal_then_polish`        annealing, then any gradient wrapper from the    box
                                  best point found
================================  ===============================================  ==========

The optimistix solvers are unconstrained, so they search z ∈ R^P with
``x = lower + (upper − lower)·sigmoid(z)`` (the reparametrisation of
:meth:`snakejax.ControllerLayout.from_unconstrained`).  Every iterate is then a valid
controller, but a bound is reached only asymptotically and a coordinate that starts near
one bound with its optimum at the other moves slowly (sigmoid' ≈ 0.006 at x = 0.994).  jaxopt is the library here with
native box constraints; note that **jaxopt is no longer maintained** (its authors point to
optax and optimistix), but L-BFGS-B has no counterpart in those yet, so it is used as is.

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

import dataclasses
import math
import time
from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float, PRNGKeyArray

from ..task import gradients
from . import anneal, smoothing
from .problem import CostModel as CostModel  # re-exported: optimize.CostModel etc. stay valid
from .problem import Problem, Result, _args_axis, _check_budget, _check_starts, _map_args, _result
from .problem import smoothed_problem as smoothed_problem
from .problem import worm_problem as worm_problem

OPTIMISTIX_SOLVERS = ("bfgs", "ncg", "gd")
EVOSAX_STRATEGIES = ("cma_es", "open_es")
ESTIMATORS = ("first_order", "zeroth_order")


def evosax_available() -> bool:
    """Whether the optional dependency evosax imports (``pip install snakejax[evo]``)."""
    try:
        import evosax  # noqa: F401
    except Exception:
        return False
    return True


# -- the problem and its budget ---------------------------------------------------------------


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


# -- zeroth-order baselines ------------------------------------------------------------------


def evosax_es(
    problem: Problem,
    x0: Float[ArrayLike, "S P"],
    budget: float,
    strategy: str = "cma_es",
    *,
    key: PRNGKeyArray,
    args: Any = None,
    population: int = 16,
    std_init: float = 0.2,
    learning_rate: float = 0.05,
) -> Result:
    """evosax CMA-ES or OpenAI-ES (ask/tell in a ``lax.scan``), the mean started at x0.

    Candidates are clipped onto the box before evaluation; ``std_init`` is in x units
    (box sides are 1 for the worm's weights and period).  Open_ES uses
    ``optax.adam(learning_rate)`` on its gradient estimate.  Generations = budget /
    (population × one evaluation).  Needs the optional dependency evosax.
    """
    if strategy not in EVOSAX_STRATEGIES:
        raise ValueError(f"evosax strategy must be one of {EVOSAX_STRATEGIES}, got {strategy!r}")
    if not evosax_available():
        raise ImportError("evosax is not installed: pip install 'snakejax[evo]'")
    import optax
    from evosax.algorithms import CMA_ES, Open_ES

    t0 = time.perf_counter()
    x0 = _check_starts(problem, x0)
    if not isinstance(population, int) or population < 2 or population % 2:
        raise ValueError(f"population must be an even integer >= 2, got {population!r}")
    n_gen = _check_budget(budget, problem.value_cost(population), "generation")
    # evosax keeps its state in JAX's default float (float64 under x64): run it there and
    # cast candidates to the problem's dtype for evaluation.
    f_es, f = jnp.result_type(float), x0.dtype
    x0_es = x0.astype(f_es)
    if strategy == "cma_es":
        es = CMA_ES(population_size=population, solution=x0_es[0])
        params = es.default_params.replace(std_init=jnp.asarray(std_init, f_es))
    else:
        es = Open_ES(population_size=population, solution=x0_es[0], optimizer=optax.adam(learning_rate),
                     std_schedule=optax.constant_schedule(std_init))
        params = es.default_params
    S = x0.shape[0]
    keys = jax.random.split(key, S)

    def one(x, k, a):
        st = es.init(jax.random.fold_in(k, 0x7FFFFFFF), x, params)

        def body(st, i):
            k_ask, k_tell = jax.random.split(jax.random.fold_in(k, i))
            pop, st = es.ask(k_ask, st, params)
            fit = jax.vmap(lambda y: problem.loss(problem.project(y.astype(f)), a))(pop).astype(f_es)
            fit = jnp.where(jnp.isfinite(fit), fit, jnp.inf)
            st, _ = es.tell(k_tell, pop, fit, st, params)
            return st, None

        st, _ = jax.lax.scan(body, st, jnp.arange(n_gen))
        return problem.project(st.best_solution.astype(f)), st.best_fitness.astype(f)

    x, loss = jax.jit(lambda x, k, a: jax.vmap(one, in_axes=(0, 0, _args_axis(a)))(x, k, a))(x0_es, keys, args)
    return _result(f"evosax-{strategy.replace('_', '-')}", problem, x, loss, n_gen * population, 0, n_gen, t0)


def annealing(
    problem: Problem,
    keys: PRNGKeyArray,
    budget: float,
    strategy: str = "restart",
    *,
    args: Any = None,
    config: anneal.AnnealConfig | None = None,
) -> Result:
    """The original's restart annealing or Metropolis chains (:mod:`snakejax.search.anneal`).

    Args:
        keys: (S,) PRNG keys, one run each (annealing draws its own uniform starts).
        budget: simulated steps per run; iterations = budget / (population × evaluation).
        strategy: ``"restart"`` (:class:`~snakejax.search.anneal.RestartAnnealing`) or
            ``"metropolis"`` (:class:`~snakejax.search.anneal.MetropolisAnnealing`).
        config: :class:`~snakejax.search.anneal.AnnealConfig` (population, cooling, step scale).
    """
    t0 = time.perf_counter()
    config = anneal.AnnealConfig() if config is None else config
    keys = jnp.asarray(keys)
    n_iter = _check_budget(budget, problem.value_cost(config.population), "iteration")
    f = problem.lower.dtype
    strat = anneal.make_strategy(strategy, problem.lower.astype(f), problem.upper.astype(f))
    cfg = jax.tree_util.tree_map(lambda x: x.astype(f) if eqx.is_inexact_array(x) else x, config)

    def one(k, a):
        def evaluate(pop):
            s = -jax.vmap(lambda y: problem.loss(y, a))(pop)
            return s, jnp.isfinite(s)

        st, _ = anneal.anneal_scan(strat, cfg, evaluate, k, n_iter)
        return st.best_params, -st.best_score

    x, loss = jax.jit(lambda k, a: jax.vmap(one, in_axes=(0, _args_axis(a)))(k, a))(keys, args)
    return _result(f"anneal-{strategy}", problem, x, loss, n_iter * config.population, 0, n_iter, t0)


def anneal_then_polish(
    problem: Problem,
    keys: PRNGKeyArray,
    budget: float,
    *,
    fraction: float = 0.5,
    strategy: str = "restart",
    config: anneal.AnnealConfig | None = None,
    polish: Callable[..., Result] | None = None,
    args: Any = None,
) -> Result:
    """Hybrid: annealing for ``fraction`` of the budget, then ``polish`` (a gradient wrapper,
    default BFGS through :func:`optimistix_minimise`) from its best point for the rest.

    ``polish(problem, x0, budget, args=args)`` must return a :class:`Result`; the better of
    the two answers is returned, with both budgets summed.
    """
    if not 0 < fraction < 1:
        raise ValueError(f"fraction must be in (0, 1), got {fraction!r}")
    t0 = time.perf_counter()
    polish = polish or (lambda p, x, b, args=None: optimistix_minimise(p, x, b, "bfgs", args=args))
    first = annealing(problem, keys, fraction * budget, strategy, args=args, config=config)
    rest = budget - float(np.max(np.asarray(first.sim_steps)))
    if rest < problem.value_cost() + problem.gradient_cost():  # nothing left to polish with
        return dataclasses.replace(first, method=f"hybrid-{first.method}")
    second = polish(problem, first.params, rest, args=args)
    better = second.loss <= first.loss
    pick = lambda a, b: jnp.where(better.reshape((-1,) + (1,) * (a.ndim - 1)), b, a)  # noqa: E731
    return Result(
        method=f"hybrid-{first.method}+{second.method}",
        params=pick(first.params, second.params),
        loss=pick(first.loss, second.loss),
        sim_steps=first.sim_steps + second.sim_steps,
        n_values=first.n_values + second.n_values,
        n_gradients=first.n_gradients + second.n_gradients,
        iterations=first.iterations + second.iterations,
        wall_time=time.perf_counter() - t0,
    )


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
    "anneal-restart": (annealing, dict(strategy="restart")),
    "anneal-metropolis": (annealing, dict(strategy="metropolis")),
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
