"""Batched simulated annealing, and the table of every search strategy by name.

Two strategies over a box ``[lower, upper]^D``, both maximising a score, behind the ask/tell
interface of :mod:`snakejax.search.ask_tell`:

* :class:`RestartAnnealing` — the original study's algorithm, batched.  Each iteration
  proposes K candidates; each is, with probability r, a fresh uniform sample, otherwise a
  Gaussian neighbour of the best so far (clipped to the box).  The best is kept and r is
  multiplied by ``cooling`` (0.99) every iteration.  The original's pseudocode loops
  ``while (r < epsilon)``, which never runs when r starts at 1; the intended loop is
  ``while (r > epsilon)`` / a fixed number of iterations (the report ran 100), which is what
  we run.
* :class:`MetropolisAnnealing` — K independent Metropolis chains: each proposes a Gaussian
  move, accepted with probability ``min(1, exp((f' − f) / T))``; T is multiplied by
  ``temperature_cooling`` each iteration.

:data:`STRATEGIES` names every strategy — these two and the evosax evolution strategies of
:mod:`snakejax.search.evolution` — and :func:`make_strategy` builds one by name: the choices
of ``snakejax train --strategy`` and the strategies of the optimizer study
(:mod:`snakejax.search.optimize`).  The interface's names (:class:`AnnealConfig`,
:class:`AnnealState`, :class:`Strategy`, :func:`anneal_scan`, ...) are importable from here too.
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from .ask_tell import AnnealConfig as AnnealConfig
from .ask_tell import AnnealState as AnnealState
from .ask_tell import Evaluate as Evaluate
from .ask_tell import IterationRecord as IterationRecord
from .ask_tell import Strategy as Strategy
from .ask_tell import _check_told, _clean, _keep_best, _neighbours, _uniform
from .ask_tell import anneal_scan as anneal_scan
from .ask_tell import check_start as check_start
from .ask_tell import init_key as init_key
from .ask_tell import iteration as iteration
from .ask_tell import iteration_keys as iteration_keys
from .evolution import EvosaxStrategy, evosax_strategy


class RestartAnnealing(Strategy):
    """The original study's restart-style annealing, K proposals per iteration."""

    def ask(self, key, state, config):
        k_mix, k_fresh, k_step = jax.random.split(key, 3)
        K = config.population
        fresh = _uniform(k_fresh, self.lower, self.upper, (K,))
        near = _neighbours(k_step, jnp.broadcast_to(state.best_params, fresh.shape), self.lower, self.upper,
                           config.neighbour_scale)
        # Before anything was scored there is no "best" to stay near (but a warm start): sample fresh.
        explore = jax.random.uniform(k_mix, (K,), dtype=state.r.dtype) < state.r
        if self.start is None:
            explore = explore | ~jnp.isfinite(state.best_score)
        return jnp.where(explore[:, None], fresh, near)

    def tell(self, key, state, population, scores, valid, config):
        _check_told(population, scores, valid, config)
        best_params, best_score = _keep_best(state, population, _clean(scores, valid))
        return eqx.tree_at(
            lambda st: (st.best_params, st.best_score, st.r, st.iteration, st.evaluations),
            state,
            (
                best_params,
                best_score,
                state.r * config.cooling,
                state.iteration + 1,
                state.evaluations + population.shape[0],
            ),
        )


class MetropolisAnnealing(Strategy):
    """K independent Metropolis chains with a geometric temperature schedule."""

    def ask(self, key, state, config):
        started = jnp.isfinite(state.current_score)
        near = _neighbours(key, state.current, self.lower, self.upper, config.neighbour_scale)
        return jnp.where(started[:, None], near, state.current)

    def tell(self, key, state, population, scores, valid, config):
        _check_told(population, scores, valid, config)
        s = _clean(scores, valid)
        u = jax.random.uniform(key, s.shape, dtype=s.dtype)
        gain = s - state.current_score
        accept = jnp.isfinite(s) & (
            ~jnp.isfinite(state.current_score) | (gain >= 0) | (u < jnp.exp(jnp.minimum(gain, 0.0) / state.temperature))
        )
        current = jnp.where(accept[:, None], population, state.current)
        current_score = jnp.where(accept, s, state.current_score)
        best_params, best_score = _keep_best(state, population, s)
        return AnnealState(
            best_params=best_params,
            best_score=best_score,
            current=current,
            current_score=current_score,
            r=state.r * config.cooling,
            temperature=state.temperature * config.temperature_cooling,
            iteration=state.iteration + 1,
            evaluations=state.evaluations + population.shape[0],
            extra=state.extra,
        )


# -- every strategy by name ---------------------------------------------------------------------

STRATEGIES: dict[str, Callable[..., Strategy]] = {
    "restart": RestartAnnealing,
    "metropolis": MetropolisAnnealing,
    "cma-es": evosax_strategy("CMA_ES"),
    "snes": evosax_strategy("SNES"),
}
"""Every search strategy by name → its class or factory, called as ``(lower, upper, start=...)``
for annealing and ``(lower, upper, population, start=...)`` for an evolution strategy (see
:func:`make_strategy`).  The one table: ``snakejax train --strategy`` offers its names
(:data:`ALL_STRATEGIES`), the optimizer study runs them (:mod:`snakejax.search.optimize`)."""

EVOLUTION_STRATEGIES = tuple(name for name, make in STRATEGIES.items() if getattr(make, "func", None) is EvosaxStrategy)
"""The names in :data:`STRATEGIES` of evosax strategies (they need the ``evo`` extra and a population)."""

ALL_STRATEGIES = tuple(STRATEGIES)
"""Every ``snakejax train --strategy``: annealing, then evolution strategies."""

MIN_EVOLUTION_POPULATION = 4
"""The smallest population :func:`make_strategy` builds an evolution strategy with."""


def make_strategy(name: str, lower, upper, population: int | None = None, start=None, **options) -> Strategy:
    """The strategy called ``name`` (a key of :data:`STRATEGIES`) on the box ``[lower, upper]``,
    warm-started at ``start`` (D,) if given; the evolution strategies also need the
    ``population`` (their shapes are static, at least :data:`MIN_EVOLUTION_POPULATION`) and
    take the adapter's ``options`` (:class:`~snakejax.search.evolution.EvosaxStrategy`)."""
    if name not in STRATEGIES:
        raise ValueError(f"strategy must be one of {sorted(STRATEGIES)}, got {name!r}")
    if start is not None:
        start = jnp.asarray(start, jnp.asarray(lower).dtype)
    if name not in EVOLUTION_STRATEGIES:
        return STRATEGIES[name](lower, upper, start=start, **options)
    if population is None:
        raise ValueError(f"strategy {name!r} needs the population size")
    if int(population) < MIN_EVOLUTION_POPULATION:
        raise ValueError(f"strategy {name!r} needs a population of at least {MIN_EVOLUTION_POPULATION}, "
                         f"got {int(population)}")
    return STRATEGIES[name](lower, upper, population, start=start, **options)
