"""Annealing and evolution strategies as optimizers of a :class:`~snakejax.search.problem.Problem`.

The zeroth-order methods of the optimizer study, each run through the ask/tell strategies of
:data:`snakejax.search.anneal.STRATEGIES` and :func:`~snakejax.search.ask_tell.anneal_scan`, from
S runs at once (vmapped), on a budget in simulated steps, returning a
:class:`~snakejax.search.problem.Result`:

* :func:`evosax_es` — evosax CMA-ES or OpenAI-ES through the one evosax adapter,
  :class:`~snakejax.search.evolution.EvosaxStrategy`, its mean started at each start;
* :func:`annealing` — the original's restart annealing or Metropolis chains
  (:mod:`snakejax.search.anneal`), drawing their own starts from per-run keys;
* :func:`anneal_then_polish` — annealing for part of the budget, then a gradient optimizer of
  :mod:`snakejax.search.libraries` from the best point found.

:func:`snakejax.search.optimize.minimise` runs them by name.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float, PRNGKeyArray

from . import anneal
from .evolution import evosax_available, evosax_strategy
from .libraries import optimistix_minimise
from .problem import Problem, Result, _args_axis, _check_budget, _check_starts, _result

EVOSAX_STRATEGIES = ("cma_es", "open_es")
"""The evolution strategies :func:`evosax_es` runs: CMA-ES (the entry ``"cma-es"`` of
:data:`snakejax.search.anneal.STRATEGIES`) and OpenAI-ES (evosax's ``Open_ES``)."""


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
    """evosax CMA-ES or OpenAI-ES from each start (the distribution's mean started there).

    The strategy is :class:`~snakejax.search.evolution.EvosaxStrategy` on the problem's box in
    the parameters' own units (``std_init`` in x units: box sides are 1 for the worm's weights
    and period), told its candidates as drawn; each candidate is clipped onto the box to be
    scored.  Open_ES uses ``optax.adam(learning_rate)`` on its gradient estimate and the
    constant step ``std_init``.  A run in which no candidate scored returns NaN parameters
    and an infinite loss.  Generations = budget / (population × one evaluation), run by
    :func:`~snakejax.search.ask_tell.anneal_scan` with run key ``split(key, S)[s]``.  Needs the
    optional dependency evosax.
    """
    if strategy not in EVOSAX_STRATEGIES:
        raise ValueError(f"evosax strategy must be one of {EVOSAX_STRATEGIES}, got {strategy!r}")
    if not evosax_available():
        raise ImportError("evosax is not installed: pip install 'snakejax[evo]'")
    import optax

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
        make, options = anneal.STRATEGIES["cma-es"], {}
        config = anneal.AnnealConfig(population=population, sigma0=std_init)
    else:
        make = evosax_strategy("Open_ES")
        options = dict(optimizer=optax.adam(learning_rate), std_schedule=optax.constant_schedule(std_init))
        config = anneal.AnnealConfig(population=population)
    strat = make(problem.lower.astype(f_es), problem.upper.astype(f_es), population, start=x0_es[0],
                 box_units=False, repair=False, fixed_params=True, **options)
    keys = jax.random.split(key, x0.shape[0])

    def one(x, k, a):
        def evaluate(pop):
            s = -jax.vmap(lambda y: problem.loss(problem.project(y.astype(f)), a))(pop).astype(f_es)
            return s, jnp.isfinite(s)

        st, _ = anneal.anneal_scan(eqx.tree_at(lambda s: s.start, strat, x), config, evaluate, k, n_gen)
        found = jnp.isfinite(st.best_score)  # else no candidate scored: NaN parameters, infinite loss
        return jnp.where(found, problem.project(st.best_params.astype(f)), jnp.nan), (-st.best_score).astype(f)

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
