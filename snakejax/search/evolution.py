"""Evolution strategies from evosax behind the ask/tell interface: :class:`EvosaxStrategy`.

The one adapter of evosax in snakejax.  :class:`EvosaxStrategy` wraps an evosax algorithm
(``evosax.algorithms``, its own ``init`` / ``ask`` / ``tell``) as a
:class:`~snakejax.search.ask_tell.Strategy`, so an evolution strategy runs on the same loop,
budget counter, checkpoints and best-so-far bookkeeping as annealing: ``snakejax train
--strategy cma-es|snes`` (the table :data:`snakejax.search.anneal.STRATEGIES`) and the optimizer
study's :func:`~snakejax.search.optimize.evosax_es` both drive it.

* Coordinates (``box_units``): by default the search runs in box-normalised coordinates
  ``u = (x − lower) / (upper − lower)``, where every dimension has side 1, so one initial step
  size ``sigma0`` (:class:`AnnealConfig.sigma0 <snakejax.search.ask_tell.AnnealConfig>`, a
  fraction of each box side) fits weights and period alike; ``box_units=False`` searches the
  parameters themselves (``sigma0`` in their units).  The distribution's mean starts at the
  box centre, or at a warm start.
* Bounds (``repair``): by default candidates are projected onto the box (clipped) before
  ``ask`` returns them, the evosax state is told the projected points (the distribution
  learns from what was evaluated), and the mean is clipped back into the box after each
  update.  ``repair=False`` returns the candidates as drawn — they may lie outside the box,
  and the caller scores their projection — and tells evosax those.
* evosax minimises; the fitness told is ``−score``, and invalid or non-finite scores are told
  as the worst finite value of the population plus one (rank-based shaping only sees order).
* ``ask`` must not change the algorithm's state in a key-dependent way, because the interface
  returns only the population: ``tell`` recomputes the ask-side update (CMA-ES's
  eigendecomposition) from the state alone.  :data:`ALGORITHMS` lists the evosax algorithms
  for which this holds.
* The evosax state lives in :attr:`AnnealState.extra <snakejax.search.ask_tell.AnnealState>`,
  its floats in the bounds' dtype and every leaf strongly typed, so a checkpointed state
  resumes bit for bit.

evosax is an optional dependency (``pip install 'snakejax[evo]'``); building one of these
strategies without it raises an ``ImportError`` naming the extra.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from .ask_tell import AnnealConfig, AnnealState, Strategy, _check_told, _clean, _keep_best

ALGORITHMS = ("CMA_ES", "SNES", "Open_ES")
"""The evosax algorithm classes the adapter runs: each leaves the state unchanged in ``ask``
except for key-independent parts (CMA-ES's eigendecomposition of C)."""


def evosax_available() -> bool:
    """Whether the optional dependency evosax imports (``pip install 'snakejax[evo]'``)."""
    try:
        import evosax.algorithms  # noqa: F401
    except Exception:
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

    Args:
        algorithm: the evosax class, one of :data:`ALGORITHMS`.
        lower, upper: the box, (D,) each; start: an optional warm start (D,) inside it.
        population: K, candidates per iteration (the algorithm's shapes are static).
        box_units: search box-normalised coordinates (default) or the parameters' own.
        repair: project candidates onto the box before they are scored and told (default),
            or return and tell them as drawn (see the module doc).
        fixed_params: evaluate the algorithm's default parameters once, here (``True``), or
            inside every traced call (``False``, the default).  The two can differ in the
            last bit (inside a trace XLA computes them when it compiles), and so can the runs.
        **options: keyword arguments of the evosax class (e.g. ``Open_ES``'s ``optimizer``
            and ``std_schedule``).  Where the algorithm has an ``std_init`` parameter it is
            the config's ``sigma0``.

    ``best_params`` / ``best_score`` keep the best candidate *scored* (not the distribution's
    mean), as for annealing; ``r`` reports the mean step size.
    """

    algorithm_name: str = eqx.field(static=True)
    population: int = eqx.field(static=True)
    box_units: bool = eqx.field(static=True)
    repair: bool = eqx.field(static=True)
    algorithm: Any = eqx.field(static=True)
    params: Any = None

    def __init__(self, algorithm: str, lower, upper, population: int, start=None, *, box_units: bool = True,
                 repair: bool = True, fixed_params: bool = False, **options):
        if algorithm not in ALGORITHMS:
            raise ValueError(f"evosax algorithm must be one of {list(ALGORITHMS)}, got {algorithm!r}")
        if not evosax_available():
            raise ImportError(f"evosax's {algorithm} needs evosax: pip install 'snakejax[evo]'")
        import evosax.algorithms as algorithms

        self.lower, self.upper, self.start = lower, upper, start  # converted and checked by Strategy's fields
        self.algorithm_name, self.population = algorithm, int(population)
        self.box_units, self.repair = bool(box_units), bool(repair)
        if self.population < 2 or (algorithm == "Open_ES" and self.population % 2):
            raise ValueError(f"evosax's {algorithm} needs a population of at least 2"
                             f"{' (even)' if algorithm == 'Open_ES' else ''}, got {self.population}")
        solution = jnp.zeros(self.lower.shape, self.lower.dtype)
        self.algorithm = getattr(algorithms, algorithm)(population_size=self.population, solution=solution, **options)
        self.params = self.algorithm.default_params if fixed_params else None

    def _params(self, config: AnnealConfig):
        p = self.algorithm.default_params if self.params is None else self.params
        if hasattr(p, "std_init"):
            p = p.replace(std_init=jnp.asarray(config.sigma0, self.lower.dtype))
        return p

    def _to_params(self, u):
        """Search coordinates → the parameters (projected onto the box when repairing)."""
        if self.box_units:
            return self.lower + (self.upper - self.lower) * (jnp.clip(u, 0.0, 1.0) if self.repair else u)
        return jnp.clip(u, self.lower, self.upper) if self.repair else u

    def _from_params(self, x):
        return (x - self.lower) / (self.upper - self.lower) if self.box_units else x

    def _clip_mean(self, mean):
        return jnp.clip(mean, 0.0, 1.0) if self.box_units else jnp.clip(mean, self.lower, self.upper)

    def init(self, key, config: AnnealConfig) -> AnnealState:
        K, f = config.population, self.lower.dtype
        if K != self.population:
            raise ValueError(f"strategy built for population {self.population}, config has {K}")
        k_start, k_es = jax.random.split(key)
        if self.start is not None:
            centre = self._from_params(self.start)
        else:
            centre = jnp.full(self.lower.shape, 0.5, f) if self.box_units else (self.lower + self.upper) / 2
        inner = _canonical(self.algorithm.init(k_es, centre, self._params(config)), f)
        return eqx.tree_at(lambda st: (st.r, st.temperature, st.extra), super().init(k_start, config),
                           (jnp.asarray(config.sigma0, f), jnp.asarray(0.0, f), inner), is_leaf=lambda x: x is None)

    def ask(self, key, state: AnnealState, config: AnnealConfig):
        u, _ = self.algorithm.ask(key, state.extra, self._params(config))
        return self._to_params(u.astype(self.lower.dtype))

    def tell(self, key, state: AnnealState, population, scores, valid, config: AnnealConfig) -> AnnealState:
        _check_told(population, scores, valid, config)
        params = self._params(config)
        s = _clean(scores, valid)
        worst = jnp.min(jnp.where(jnp.isfinite(s), s, jnp.inf))
        worst = jnp.where(jnp.isfinite(worst), worst, 0.0)
        fitness = jnp.where(jnp.isfinite(s), -s, -worst + 1.0)
        # the ask-side update (key independent for ALGORITHMS), then the evosax tell
        _, inner = self.algorithm.ask(key, state.extra, params)
        inner, _ = self.algorithm.tell(key, self._from_params(population), fitness, inner, params)
        if self.repair:
            inner = inner.replace(mean=self._clip_mean(inner.mean))
        inner = _canonical(inner, self.lower.dtype)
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


def evosax_strategy(algorithm: str) -> Callable[..., EvosaxStrategy]:
    """The factory ``(lower, upper, population, start=None, **options) → EvosaxStrategy`` of
    the evosax ``algorithm`` (an entry of :data:`snakejax.search.anneal.STRATEGIES`)."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"evosax algorithm must be one of {list(ALGORITHMS)}, got {algorithm!r}")
    return functools.partial(EvosaxStrategy, algorithm)
