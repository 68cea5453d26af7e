"""Evolution strategies from evosax behind the annealing ask/tell interface.

:class:`EvosaxStrategy` wraps one evosax algorithm (``evosax.algorithms``, its own ``init`` /
``ask`` / ``tell``) as a :class:`~snakejax.search.anneal.Strategy`, so ``snakejax train
--strategy cma-es`` runs on the same loop, budget counter (simulated steps), checkpoints and
best-so-far bookkeeping as the original's annealing.

* The search runs in box-normalised coordinates ``u = (x − lower) / (upper − lower)``: every
  dimension has side 1, so one initial step size ``sigma0`` (:class:`AnnealConfig.sigma0
  <snakejax.search.anneal.AnnealConfig>`, a fraction of each box side) fits weights and
  period alike.  The distribution's mean starts at the box centre, or at a warm start.
* Candidates are projected onto the box (clipped) before they are scored, and the evosax
  state is told the projected points (the "repair" boundary handling): the distribution
  learns from what was evaluated.  The mean is clipped back into the box after each update.
* evosax minimises; the fitness told is ``−score``, and invalid or non-finite scores are told
  as the worst finite value of the population plus one (rank-based shaping only sees order).
* ``ask`` must not change the algorithm's state in a key-dependent way, because our
  interface returns only the population: ``tell`` recomputes the ask-side update (CMA-ES's
  eigendecomposition) from the state alone.  :data:`ALGORITHMS` lists the algorithms for
  which this holds.

evosax is an optional dependency (``pip install 'snakejax[evo]'``); asking for one of these
strategies without it raises an ``ImportError`` naming the extra.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from .anneal import AnnealConfig, AnnealState, Strategy, _check_told, _clean, _keep_best

ALGORITHMS: dict[str, str] = {"cma-es": "CMA_ES", "snes": "SNES"}
"""``--strategy`` name → evosax algorithm class.  Both leave the state unchanged in ``ask``
except for key-independent parts (CMA-ES's eigendecomposition of C)."""


def evosax_available() -> bool:
    """Whether the optional dependency evosax imports."""
    try:
        import evosax  # noqa: F401
    except ImportError:
        return False
    return True


def _canonical(tree, dtype):
    """Every float leaf in ``dtype``, every leaf strongly typed: the state a checkpoint stores
    and restores.  evosax computes in JAX's default float (float64 under x64) and starts
    counters as Python ints (weakly typed under jit); a leaf whose dtype or weak type changed
    between iterations would make a resumed run drift by an ulp."""
    def one(x):
        x = jnp.asarray(x)
        return jnp.asarray(x, dtype if jnp.issubdtype(x.dtype, jnp.floating) else x.dtype)

    return jax.tree_util.tree_map(one, tree)


class EvosaxStrategy(Strategy):
    """An evosax algorithm over the box ``[lower, upper]``, maximising the score.

    The evosax state lives in :attr:`AnnealState.extra`; ``best_params`` / ``best_score``
    keep the best candidate *scored* (not the distribution's mean), as for annealing.
    """

    name: str = eqx.field(static=True)
    population: int = eqx.field(static=True)
    algorithm: Any = eqx.field(static=True)

    def __init__(self, name: str, lower, upper, population: int, start=None):
        if name not in ALGORITHMS:
            raise ValueError(f"evosax strategy must be one of {sorted(ALGORITHMS)}, got {name!r}")
        if not evosax_available():
            raise ImportError(f"strategy {name!r} needs evosax: pip install 'snakejax[evo]'")
        import evosax.algorithms as algorithms

        self.lower, self.upper, self.start = lower, upper, start  # converted and checked by Strategy's fields
        self.name, self.population = name, int(population)
        if self.population < 4:
            raise ValueError(f"strategy {name!r} needs a population of at least 4, got {self.population}")
        solution = jnp.zeros(self.lower.shape, self.lower.dtype)
        self.algorithm = getattr(algorithms, ALGORITHMS[name])(population_size=self.population, solution=solution)

    def _params(self, config: AnnealConfig):
        p = self.algorithm.default_params
        return p.replace(std_init=jnp.asarray(config.sigma0, self.lower.dtype))

    def _to_box(self, u):
        return self.lower + (self.upper - self.lower) * jnp.clip(u, 0.0, 1.0)

    def _from_box(self, x):
        return (x - self.lower) / (self.upper - self.lower)

    def init(self, key, config: AnnealConfig) -> AnnealState:
        K, f = config.population, self.lower.dtype
        if K != self.population:
            raise ValueError(f"strategy built for population {self.population}, config has {K}")
        k_start, k_es = jax.random.split(key)
        centre = jnp.full(self.lower.shape, 0.5, f) if self.start is None else self._from_box(self.start)
        inner = _canonical(self.algorithm.init(k_es, centre, self._params(config)), f)
        return eqx.tree_at(lambda st: (st.r, st.temperature, st.extra), super().init(k_start, config),
                           (jnp.asarray(config.sigma0, f), jnp.asarray(0.0, f), inner), is_leaf=lambda x: x is None)

    def ask(self, key, state: AnnealState, config: AnnealConfig):
        u, _ = self.algorithm.ask(key, state.extra, self._params(config))
        return self._to_box(u.astype(self.lower.dtype))

    def tell(self, key, state: AnnealState, population, scores, valid, config: AnnealConfig) -> AnnealState:
        _check_told(population, scores, valid, config)
        params = self._params(config)
        s = _clean(scores, valid)
        worst = jnp.min(jnp.where(jnp.isfinite(s), s, jnp.inf))
        worst = jnp.where(jnp.isfinite(worst), worst, 0.0)
        fitness = jnp.where(jnp.isfinite(s), -s, -worst + 1.0)
        # the ask-side update (key independent for ALGORITHMS), then the evosax tell
        _, inner = self.algorithm.ask(key, state.extra, params)
        inner, _ = self.algorithm.tell(key, self._from_box(population), fitness, inner, params)
        inner = _canonical(inner.replace(mean=jnp.clip(inner.mean, 0.0, 1.0)), self.lower.dtype)
        best_params, best_score = _keep_best(state, population, s)
        return AnnealState(
            best_params=best_params,
            best_score=best_score,
            current=population,
            current_score=s,
            r=jnp.mean(jnp.asarray(inner.std, s.dtype)),
            temperature=state.temperature,
            iteration=state.iteration + 1,
            evaluations=state.evaluations + population.shape[0],
            extra=inner,
        )
