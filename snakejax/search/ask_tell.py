"""The ask/tell interface every search strategy implements, and the loop that drives one.

A strategy searches a box ``[lower, upper]^D`` for a high score, in the style of evosax:
``state = init(key, config)``, then per iteration ``population = ask(key, state, config)``,
the caller scores it, ``state = tell(key, state, population, scores, valid, config)``; every
method is pure.  This module holds what all strategies share:

* :class:`AnnealConfig` — the hyperparameters (population size static, the rest traced
  leaves, so a sweep can ``vmap`` over configs);
* :class:`AnnealState` — the search state (best so far, chains, schedules, counters, and a
  strategy's own state in ``extra``);
* :class:`Strategy` — the interface, constructed with the box and an optional warm start;
* :func:`iteration` / :func:`anneal_scan` — one ask → evaluate → tell, and a ``lax.scan`` of
  them, with the per-iteration keys (:func:`iteration_keys`, :func:`init_key`) that make a
  resumed run draw exactly the numbers of an uninterrupted one.

Scores that are NaN or flagged invalid count as −inf: a blown-up rollout can never become the
best.  The strategies themselves are in :mod:`snakejax.search.anneal` (annealing, and the
table of every strategy by name) and :mod:`snakejax.search.evolution` (evosax).
"""

from __future__ import annotations

import numbers
from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

Evaluate = Callable[[Float[Array, "K D"]], tuple[Float[Array, " K"], Bool[Array, " K"]]]
"""A batched objective: parameters (K, D) → (scores (K,), valid (K,))."""


class AnnealConfig(eqx.Module):
    """Annealing hyperparameters.  ``population`` is static (it fixes shapes); the rest are
    traced leaves that may be vmapped over.

    Attributes:
        population: K, candidates evaluated per iteration (original: 105).
        r0: initial exploration factor r, in [0, 1] (original: 1.0).
        cooling: r ← cooling · r each iteration, in [0, 1] (original: 0.99).
        neighbour_scale: std of a neighbour step as a fraction of each box side, in [0, 10].
        temperature0: initial Metropolis temperature (score units), in [0, 1e9].
        temperature_cooling: T ← temperature_cooling · T each iteration, in [0, 1].
        sigma0: initial step size of the evolution strategies (:mod:`snakejax.search.evolution`)
            as a fraction of each box side, in (0, 10].

    Python, numpy and JAX numbers are accepted alike; concrete values (arrays too) are checked
    against these ranges, traced ones (inside ``vmap``/``jit``) cannot be.
    """

    population: int = eqx.field(static=True)
    r0: Float[Array, ""]
    cooling: Float[Array, ""]
    neighbour_scale: Float[Array, ""]
    temperature0: Float[Array, ""]
    temperature_cooling: Float[Array, ""]
    sigma0: Float[Array, ""]

    def __init__(
        self,
        population: int = 64,
        r0=1.0,
        cooling=0.99,
        neighbour_scale=0.05,
        temperature0=0.05,
        temperature_cooling=0.97,
        sigma0=0.25,
    ):
        population = _population(population)
        for name, v, lo, hi in (
            ("r0", r0, 0.0, 1.0),
            ("cooling", cooling, 0.0, 1.0),
            ("neighbour_scale", neighbour_scale, 0.0, 10.0),
            ("temperature0", temperature0, 0.0, 1e9),
            ("temperature_cooling", temperature_cooling, 0.0, 1.0),
            ("sigma0", sigma0, 1e-12, 10.0),
        ):
            _check_range(name, v, lo, hi)
        f = jnp.result_type(float)
        self.population = population
        self.r0 = jnp.asarray(r0, f)
        self.cooling = jnp.asarray(cooling, f)
        self.neighbour_scale = jnp.asarray(neighbour_scale, f)
        self.temperature0 = jnp.asarray(temperature0, f)
        self.temperature_cooling = jnp.asarray(temperature_cooling, f)
        self.sigma0 = jnp.asarray(sigma0, f)


def _population(v) -> int:
    """``population`` as a Python int (numpy / JAX integer scalars accepted)."""
    given = v
    if hasattr(v, "shape") and hasattr(v, "dtype") and not isinstance(v, jax.core.Tracer) and tuple(v.shape) == ():
        v = v.item()
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 1:
        shown = given.item() if hasattr(given, "item") and getattr(given, "shape", None) == () else given
        raise ValueError(f"AnnealConfig.population must be a positive integer, got {shown}")
    return int(v)


def _check_range(name: str, v, lo: float, hi: float) -> None:
    """``ValueError`` unless every (concrete) value of ``v`` lies in ``[lo, hi]`` (NaN does not)."""
    if isinstance(v, jax.core.Tracer):
        return
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"AnnealConfig.{name} must be a number, got {v!r}") from None
    if not np.all((a >= lo) & (a <= hi)):
        bad = a if a.ndim == 0 else a[~((a >= lo) & (a <= hi))].ravel()[0]
        raise ValueError(f"AnnealConfig.{name} must lie in [{lo:g}, {hi:g}], got {float(bad)!r}")


def _check_told(population, scores, valid, config: AnnealConfig) -> None:
    """``tell``'s inputs must be the asked population: (K, D) candidates, K scores, K flags."""
    K = config.population
    if population.ndim != 2 or population.shape[0] != K:
        raise ValueError(f"tell: population must be the ({K}, D) candidates ask returned, got shape {population.shape}")
    if jnp.shape(scores) != (K,):
        raise ValueError(f"tell: scores must have shape ({K},), one per asked candidate, got {jnp.shape(scores)}")
    if jnp.shape(valid) not in ((K,), ()):
        raise ValueError(f"tell: valid must have shape ({K},), one per asked candidate, got {jnp.shape(valid)}")


class AnnealState(eqx.Module):
    """Search state shared by both strategies (fields unused by one strategy stay fixed).

    Attributes:
        best_params: (D,) best candidate so far; best_score: () its score (−inf before any).
        current: (K, D) Metropolis chain positions; current_score: (K,).
        r: () exploration factor; temperature: () Metropolis temperature.
        iteration: () completed iterations; evaluations: () candidates evaluated.
        extra: a strategy's own state (a pytree; the evosax state of
            :class:`~snakejax.search.evolution.EvosaxStrategy`), ``None`` for annealing.
    """

    best_params: Float[Array, " D"]
    best_score: Float[Array, ""]
    current: Float[Array, "K D"]
    current_score: Float[Array, " K"]
    r: Float[Array, ""]
    temperature: Float[Array, ""]
    iteration: Int[Array, ""]
    evaluations: Int[Array, ""]
    extra: Any = None


def check_start(start, lower, upper) -> None:
    """``ValueError`` unless ``start`` is a finite (D,) point of the box ``[lower, upper]``."""
    start = np.asarray(start)
    if start.shape != np.shape(lower):
        raise ValueError(f"start must be one candidate of shape {np.shape(lower)}, got shape {start.shape}")
    if not np.all(np.isfinite(start)):
        raise ValueError("start holds NaN or inf")
    lo, hi = np.asarray(lower), np.asarray(upper)
    out = np.flatnonzero((start < lo) | (start > hi))
    if out.size:
        i = int(out[0])
        raise ValueError(f"start[{i}] = {float(start[i]):g} is outside its bounds [{float(lo[i]):g}, {float(hi[i]):g}]"
                         f" ({out.size} of {start.size} parameters outside)")


def _uniform(key, lower, upper, shape):
    return lower + (upper - lower) * jax.random.uniform(key, shape + lower.shape, dtype=lower.dtype)


def _neighbours(key, centre, lower, upper, scale):
    step = scale * (upper - lower) * jax.random.normal(key, centre.shape, dtype=centre.dtype)
    return jnp.clip(centre + step, lower, upper)


def _clean(scores, valid):
    return jnp.where(valid & jnp.isfinite(scores), scores, -jnp.inf)


def _keep_best(state, population, s):
    """(best_params, best_score) after cleaned scores ``s`` of ``population``: the best so far
    unless this population holds a strictly better candidate."""
    i = jnp.argmax(s)
    better = s[i] > state.best_score
    return jnp.where(better, population[i], state.best_params), jnp.where(better, s[i], state.best_score)


class Strategy(eqx.Module):
    """Ask/tell interface.  ``init → (ask → evaluate → tell)*``; all methods are pure.

    Construct with the box: ``RestartAnnealing(lower, upper)`` (both (D,)), and optionally a
    warm ``start`` (D,) inside it: the search then begins there instead of anywhere in the box
    (annealing keeps near it while it explores with probability r, Metropolis chains start at
    it and around it, an evolution strategy centres its first distribution on it).  The
    strategies by name: :data:`snakejax.search.anneal.STRATEGIES`.
    """

    # numpy bounds become JAX arrays of an available dtype (float64 numpy without x64: float32)
    lower: Float[Array, " D"] = eqx.field(converter=jnp.asarray)
    upper: Float[Array, " D"] = eqx.field(converter=jnp.asarray)
    start: Float[Array, " D"] | None = eqx.field(default=None, converter=lambda x: x if x is None else jnp.asarray(x))

    def __check_init__(self):
        if self.start is not None:
            check_start(self.start, self.lower, self.upper)

    def init(self, key: PRNGKeyArray, config: AnnealConfig) -> AnnealState:
        K, f = config.population, self.lower.dtype
        if self.start is None:
            start = _uniform(key, self.lower, self.upper, (K,))
        else:  # chain 0 at the start, the others a neighbour step around it
            around = _neighbours(key, jnp.broadcast_to(self.start.astype(f), (K,) + self.lower.shape), self.lower,
                                 self.upper, config.neighbour_scale)
            start = around.at[0].set(self.start.astype(f))
        return AnnealState(
            best_params=start[0],
            best_score=jnp.array(-jnp.inf, f),
            current=start,
            current_score=jnp.full((K,), -jnp.inf, f),
            r=config.r0.astype(f),
            temperature=config.temperature0.astype(f),
            iteration=jnp.array(0, jnp.int32),
            evaluations=jnp.array(0, jnp.int32),
        )

    def ask(self, key, state: AnnealState, config: AnnealConfig) -> Float[Array, "K D"]:
        """The (K, D) candidates of this iteration, inside the box (an evolution strategy
        built with ``repair=False`` returns them as drawn)."""
        raise NotImplementedError

    def tell(self, key, state: AnnealState, population, scores, valid, config: AnnealConfig) -> AnnealState:
        """The state after scoring the asked ``population`` (K, D): ``scores`` (K,) and
        ``valid`` (K,); other shapes are a ``ValueError``."""
        raise NotImplementedError


class IterationRecord(eqx.Module):
    """What one iteration saw: the population's scores and the state after ``tell``."""

    best_score: Float[Array, ""]
    mean: Float[Array, ""]
    std: Float[Array, ""]
    valid_fraction: Float[Array, ""]
    r: Float[Array, ""]
    temperature: Float[Array, ""]
    evaluations: Int[Array, ""]


def iteration(strategy: Strategy, config: AnnealConfig, evaluate: Evaluate, key, state: AnnealState):
    """One ask → evaluate → tell.  ``key`` is the run key; the iteration's key is derived from
    it and ``state.iteration`` so that a resumed run draws exactly the same numbers."""
    k_ask, k_tell = iteration_keys(key, state.iteration)
    pop = strategy.ask(k_ask, state, config)
    scores, valid = evaluate(pop)
    new = strategy.tell(k_tell, state, pop, scores, valid, config)
    s = _clean(scores, valid)
    ok = jnp.isfinite(s)
    n_ok = jnp.maximum(jnp.sum(ok), 1)
    mean = jnp.sum(jnp.where(ok, s, 0.0)) / n_ok
    std = jnp.sqrt(jnp.sum(jnp.where(ok, (s - mean) ** 2, 0.0)) / n_ok)
    rec = IterationRecord(
        best_score=new.best_score,
        mean=mean,
        std=std,
        valid_fraction=jnp.mean(ok.astype(s.dtype)),
        r=new.r,
        temperature=new.temperature,
        evaluations=new.evaluations,
    )
    return new, rec


def iteration_keys(key, i):
    """The (ask, tell) keys of iteration ``i`` of the run keyed by ``key``."""
    return jax.random.split(jax.random.fold_in(key, i))


def init_key(key):
    """The key :meth:`Strategy.init` uses: a stream apart from the per-iteration keys."""
    return jax.random.fold_in(key, 0x7FFFFFFF)


def anneal_scan(strategy: Strategy, config: AnnealConfig, evaluate: Evaluate, key, iterations: int):
    """Run ``iterations`` iterations inside ``lax.scan`` (jittable, vmappable over ``config``
    and ``key``).  Returns the final state and the stacked per-iteration records."""
    state = strategy.init(init_key(key), config)
    return jax.lax.scan(lambda st, _: iteration(strategy, config, evaluate, key, st), state, None, length=iterations)
