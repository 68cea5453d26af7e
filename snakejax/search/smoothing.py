"""The Gaussian-smoothed objective F_σ(x) = E_ε[f(x + σ·s⊙ε)], ε ~ N(0, I), and its gradient.

Over long horizons the rollout is chaotic: f is differentiable but its gradient is huge and
changes on scales far below any useful step (:mod:`snakejax.engine.gradients`).  Smoothing
replaces f by its average over a Gaussian neighbourhood of per-coordinate width ``σ·s``
(``scale`` s, e.g. the controller box's sides so that σ is a fraction of each range).
F_σ is smooth for any f, and its gradient has two unbiased Monte-Carlo estimators:

* **first order** (pathwise, "reparametrisation"):
  ``∇F_σ(x) = E[∇f(x + σ s⊙ε)]`` — the average of per-sample gradients
  (:func:`first_order`).  Low variance where f is smooth on the scale σ; useless where the
  per-sample gradients are dominated by chaos (their variance grows like e^(2λT)).
* **zeroth order** (score function, "evolution strategies"):
  ``∇F_σ(x) = E[f(x + σ s⊙ε) ε] / (σ s)`` (:func:`zeroth_order`), with antithetic pairs
  (±ε, the central-difference form ``(f(x+) − f(x−)) ε / (2σ s)``) or a baseline to cut
  variance.  Needs only values (a forward pass each, no backward pass); its variance
  grows with the dimension and with the spread of f, not with the gradient's size.

Both estimators return an :class:`Estimate` with the per-sample terms, so their variance
and their agreement (cosine) can be measured (``experiments/gradient_vs_annealing.py``).
:func:`perturbations` draws the noise; pass the same noise twice to get common random
numbers, and use :func:`smoothed` for the sample-average approximation (a deterministic,
smooth function of x for fixed noise, fit for line-search optimizers).

Everything here is generic (any ``f: (P,) -> scalar``), pure and traceable; a bounded
domain is handled by composing f with a projection (e.g. ``f∘ControllerLayout.project``),
which keeps both estimators unbiased for the smoothed composite.
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

BASELINES = ("mean", "center", "none")


class Estimate(eqx.Module):
    """A Monte-Carlo estimate of F_σ and its gradient at one point.

    Attributes:
        value: () mean of the sampled values of f (an unbiased estimate of F_σ(x)).
        grad: (P,) the gradient estimate: the mean of ``terms``.
        terms: (M, P) the M independent terms averaged into ``grad`` (per-sample gradients,
            or per-pair / per-sample zeroth-order terms); their spread gives the variance.
        values: (n,) the sampled values of f.
        n_values: static, evaluations of f used (value only).
        n_gradients: static, value-and-gradient evaluations used.
    """

    value: Float[Array, ""]
    grad: Float[Array, " P"]
    terms: Float[Array, "M P"]
    values: Float[Array, " n"]
    n_values: int = eqx.field(static=True)
    n_gradients: int = eqx.field(static=True)

    @property
    def covariance_trace(self) -> Float[Array, ""]:
        """Trace of the estimated covariance of ``grad``: Σ_j Var(terms_j) / M."""
        m = self.terms.shape[0]
        return jnp.sum(jnp.var(self.terms, axis=0, ddof=1 if m > 1 else 0)) / m

    @property
    def relative_std(self) -> Float[Array, ""]:
        """``sqrt(covariance_trace) / |grad|``: 1 or more means the estimate is mostly noise."""
        return jnp.sqrt(self.covariance_trace) / jnp.maximum(jnp.linalg.norm(self.grad), 1e-30)


def perturbations(
    key: PRNGKeyArray, n_samples: int, dim: int, *, antithetic: bool = True, dtype=None
) -> Float[Array, "n P"]:
    """Standard-normal noise (n_samples, dim); with ``antithetic`` the second half is the
    negated first half (row i + n/2 = −row i), so ``n_samples`` must be even."""
    if not isinstance(n_samples, int) or n_samples < 1:
        raise ValueError(f"n_samples must be a positive integer, got {n_samples!r}")
    if not isinstance(dim, int) or dim < 1:
        raise ValueError(f"dim must be a positive integer, got {dim!r}")
    dtype = jnp.result_type(float) if dtype is None else dtype
    if antithetic:
        if n_samples % 2:
            raise ValueError(f"antithetic sampling needs an even n_samples, got {n_samples}")
        half = jax.random.normal(key, (n_samples // 2, dim), dtype)
        return jnp.concatenate([half, -half])
    return jax.random.normal(key, (n_samples, dim), dtype)


def _points(x, eps, sigma, scale):
    x = jnp.asarray(x)
    if x.ndim != 1:
        raise ValueError(f"x must be a flat (P,) vector, got shape {x.shape}")
    eps = jnp.asarray(eps, x.dtype)
    if eps.ndim != 2 or eps.shape[1] != x.shape[0]:
        raise ValueError(f"noise must have shape (n, {x.shape[0]}), got {eps.shape}")
    step = jnp.asarray(sigma, x.dtype) * jnp.broadcast_to(jnp.asarray(scale, x.dtype), x.shape)
    return x + step * eps, step


def smoothed(
    fn: Callable[[Float[Array, " P"]], Float[Array, ""]],
    eps: Float[ArrayLike, "n P"],
    sigma: float | Float[ArrayLike, ""],
    scale: float | Float[ArrayLike, " P"] = 1.0,
) -> Callable[[Float[Array, " P"]], Float[Array, ""]]:
    """The sample-average approximation ``x ↦ mean_i f(x + σ s⊙ε_i)`` for fixed noise ``eps``.

    A deterministic function of x (common random numbers): differentiating it gives
    exactly :func:`first_order`'s estimate, and line searches see a consistent function.
    """

    def f(x):
        pts, _ = _points(x, eps, sigma, scale)
        return jnp.mean(jax.vmap(fn)(pts))

    return f


def first_order(
    fn: Callable | None,
    x: Float[ArrayLike, " P"],
    eps: Float[ArrayLike, "n P"],
    sigma: float | Float[ArrayLike, ""],
    scale: float | Float[ArrayLike, " P"] = 1.0,
    *,
    value_and_grad: Callable | None = None,
) -> Estimate:
    """Average of per-sample gradients: ``∇F_σ(x) ≈ mean_i ∇f(x + σ s⊙ε_i)``.

    Args:
        fn: ``f: (P,) -> scalar`` (differentiated with ``jax.value_and_grad`` unless
            ``value_and_grad`` is given).
        x: (P,) point.
        eps: (n, P) standard-normal noise (:func:`perturbations`).
        sigma: smoothing width, in units of ``scale``.
        scale: per-coordinate unit of the noise (scalar or (P,)).
        value_and_grad: ``(P,) -> (value, (P,) grad)``, e.g. a forward-mode or checkpointed
            gradient from :mod:`snakejax.engine.gradients`.

    Returns:
        :class:`Estimate` with the n per-sample gradients as ``terms``.
    """
    if value_and_grad is None:
        if fn is None:
            raise ValueError("first_order needs fn or value_and_grad")
        value_and_grad = jax.value_and_grad(fn)
    pts, _ = _points(x, eps, sigma, scale)
    values, grads = jax.vmap(value_and_grad)(pts)
    n = pts.shape[0]
    return Estimate(value=jnp.mean(values), grad=jnp.mean(grads, 0), terms=grads, values=values, n_values=0, n_gradients=n)


def zeroth_order(
    fn: Callable[[Float[Array, " P"]], Float[Array, ""]],
    x: Float[ArrayLike, " P"],
    eps: Float[ArrayLike, "n P"],
    sigma: float | Float[ArrayLike, ""],
    scale: float | Float[ArrayLike, " P"] = 1.0,
    *,
    antithetic: bool = True,
    baseline: str = "mean",
    center_value: Float[ArrayLike, ""] | None = None,
) -> Estimate:
    """The Gaussian score-function estimator ``∇F_σ(x) ≈ mean_i f(x + σ s⊙ε_i) ε_i / (σ s)``.

    Args:
        fn: ``f: (P,) -> scalar``; only values are used.
        x, eps, sigma, scale: as :func:`first_order`.
        antithetic: ``eps`` comes in ± pairs (rows i and i + n/2 negated, as
            :func:`perturbations` draws them); the pair terms
            ``(f(x + σsε) − f(x − σsε)) ε / (2σs)`` are used and no baseline is needed.
        baseline: without antithetic pairs, what is subtracted from each value:
            ``"mean"`` (leave-one-out mean of the other samples: unbiased),
            ``"center"`` (f(x): one more evaluation, or ``center_value`` if given) or
            ``"none"``.

    Returns:
        :class:`Estimate` with n/2 pair terms (antithetic) or n sample terms.
    """
    if baseline not in BASELINES:
        raise ValueError(f"baseline must be one of {BASELINES}, got {baseline!r}")
    x = jnp.asarray(x)
    pts, step = _points(x, eps, sigma, scale)
    eps = jnp.asarray(eps, x.dtype)
    values = jax.vmap(fn)(pts)
    n = pts.shape[0]
    n_values = n
    if antithetic:
        if n % 2:
            raise ValueError(f"antithetic estimation needs an even number of samples, got {n}")
        h = n // 2
        terms = ((values[:h] - values[h:]) / 2.0)[:, None] * eps[:h] / step
    else:
        if baseline == "mean":
            if n < 2:
                raise ValueError("the leave-one-out mean baseline needs at least 2 samples")
            b = (jnp.sum(values) - values) / (n - 1)
        elif baseline == "center":
            if center_value is None:
                center_value = fn(x)
                n_values += 1
            b = jnp.broadcast_to(jnp.asarray(center_value, values.dtype), values.shape)
        else:
            b = jnp.zeros_like(values)
        terms = (values - b)[:, None] * eps / step
    return Estimate(
        value=jnp.mean(values), grad=jnp.mean(terms, 0), terms=terms, values=values, n_values=n_values, n_gradients=0
    )


def cosine(a: Float[ArrayLike, " P"], b: Float[ArrayLike, " P"]) -> Float[Array, ""]:
    """Cosine of the angle between two gradient estimates (0 for a zero vector)."""
    a, b = jnp.asarray(a), jnp.asarray(b)
    den = jnp.linalg.norm(a) * jnp.linalg.norm(b)
    return jnp.where(den > 0, jnp.dot(a, b) / jnp.where(den > 0, den, 1.0), 0.0)
