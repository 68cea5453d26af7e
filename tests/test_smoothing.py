"""The smoothed objective's two gradient estimators agree in expectation: exactly known
smoothed gradients of analytic functions, and each other on a short worm horizon."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax import gradients, smoothing
from snakejax.control.gait import GaitConfig
from snakejax.task.objective import ObjectiveConfig, horizon_steps

F64 = jnp.float64


def _z(est, exact):
    """Per-coordinate z-scores of an estimate's mean against the exact value."""
    se = np.sqrt(np.var(np.asarray(est.terms), axis=0, ddof=1) / est.terms.shape[0])
    return (np.asarray(est.grad) - np.asarray(exact)) / np.maximum(se, 1e-300)


def test_quadratic_and_sine_smoothed_gradients_are_unbiased():
    """For f = ½xᵀAx + bᵀx + Σ sin x, ∇F_σ = Ax + b + cos(x)·exp(−σ²s²/2) exactly."""
    A = jnp.array([[2.0, 0.3, 0.0, 0.1], [0.3, 1.0, -0.2, 0.0], [0.0, -0.2, 3.0, 0.4], [0.1, 0.0, 0.4, 0.5]], F64)
    b = jnp.array([1.0, -2.0, 0.5, 0.0], F64)

    def f(x):
        return 0.5 * x @ A @ x + b @ x + jnp.sum(jnp.sin(x))

    x = jnp.array([0.3, -0.7, 1.1, 0.2], F64)
    sigma, scale = 0.3, jnp.array([1.0, 2.0, 0.5, 1.0], F64)
    exact = A @ x + b + jnp.cos(x) * jnp.exp(-0.5 * (sigma * scale) ** 2)
    key = jax.random.PRNGKey(0)
    n = 20000
    eps_a = smoothing.perturbations(key, n, 4, antithetic=True, dtype=F64)
    eps_i = smoothing.perturbations(key, n, 4, antithetic=False, dtype=F64)
    np.testing.assert_array_equal(eps_a[n // 2 :], -eps_a[: n // 2])
    estimates = [
        smoothing.first_order(f, x, eps_a, sigma, scale),
        smoothing.zeroth_order(f, x, eps_a, sigma, scale, antithetic=True),
        smoothing.zeroth_order(f, x, eps_i, sigma, scale, antithetic=False, baseline="mean"),
        smoothing.zeroth_order(f, x, eps_i, sigma, scale, antithetic=False, baseline="center"),
        smoothing.zeroth_order(f, x, eps_i, sigma, scale, antithetic=False, baseline="none"),
    ]
    for est in estimates:
        z = _z(est, exact)
        assert np.all(np.abs(z) < 4.5), z
    # Variance reduction: antithetic pairs beat no baseline by a wide margin here.
    assert float(estimates[1].covariance_trace) < 0.2 * float(estimates[4].covariance_trace)
    # Bookkeeping.
    assert estimates[0].n_gradients == n and estimates[0].n_values == 0
    assert estimates[1].n_values == n and estimates[1].terms.shape == (n // 2, 4)
    assert estimates[3].n_values == n + 1
    # The smoothed value is an unbiased estimate of F_σ(x) = f(x) + ½σ² Σ A_ii s_i² + Σ sin terms.
    F = 0.5 * x @ A @ x + b @ x + 0.5 * sigma**2 * jnp.sum(jnp.diag(A) * scale**2) + jnp.sum(
        jnp.sin(x) * jnp.exp(-0.5 * (sigma * scale) ** 2))
    se = np.std(np.asarray(estimates[4].values)) / np.sqrt(n)
    assert abs(float(estimates[4].value) - float(F)) < 4.5 * se


def test_sample_average_is_deterministic_and_its_gradient_is_the_first_order_estimate():
    def f(x):
        return jnp.sum(jnp.cos(3 * x) * x**2)

    x = jnp.array([0.2, -0.4, 0.9], F64)
    eps = smoothing.perturbations(jax.random.PRNGKey(1), 16, 3, dtype=F64)
    F = smoothing.smoothed(f, eps, 0.1, 2.0)
    v, g = jax.value_and_grad(F)(x)
    est = smoothing.first_order(f, x, eps, 0.1, 2.0)
    np.testing.assert_allclose(v, est.value, rtol=1e-13)
    np.testing.assert_allclose(g, est.grad, rtol=1e-12)
    assert float(F(x)) == float(F(x))
    assert float(smoothing.cosine(g, est.grad)) == pytest.approx(1.0)
    assert float(smoothing.cosine(g, jnp.zeros(3))) == 0.0


def test_boundary_errors():
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="even"):
        smoothing.perturbations(key, 5, 3, antithetic=True)
    with pytest.raises(ValueError, match="n_samples"):
        smoothing.perturbations(key, 0, 3)
    eps = smoothing.perturbations(key, 4, 3)
    with pytest.raises(ValueError, match="noise"):
        smoothing.first_order(jnp.sum, jnp.zeros(4), eps, 0.1)
    with pytest.raises(ValueError, match="baseline"):
        smoothing.zeroth_order(jnp.sum, jnp.zeros(3), eps, 0.1, baseline="median")
    with pytest.raises(ValueError, match="fn or value_and_grad"):
        smoothing.first_order(None, jnp.zeros(3), eps, 0.1)


@pytest.mark.slow  # ~2 min; unbiasedness is checked analytically by default
def test_estimators_agree_on_a_short_worm_horizon():
    """First order (16 per-sample gradients) and zeroth order (512 antithetic values) of the
    smoothed surrogate agree within their combined standard errors on a 0.2-s horizon."""
    spec = sj.WormSpec(n_segments=3, n_muscles=2)
    system = sj.make_system(spec, dtype=F64)
    layout = sj.ControllerLayout(n_muscles=2)
    cfg = ObjectiveConfig(gait=GaitConfig(march_time=0.15, max_pause=0.05, pause="pd", switching="smooth",
                                          blend_time=0.025), n_cycles=1)
    n = horizon_steps(cfg, 2e-3)
    theta = jnp.asarray(np.r_[np.linspace(0.2, 0.8, 18), 0.3737], F64)
    lo, hi = (jnp.asarray(b, F64) for b in layout.bounds())
    scale = hi - lo

    def f(th):
        return sj.rollout(system, jnp.clip(th, lo, hi), 2e-3, n, layout, cfg).surrogate

    def vg(th):
        return gradients.value_and_grad(f, th, mode="reverse")

    sigma = 0.05
    key_f, key_z = jax.random.split(jax.random.PRNGKey(3))
    fo = jax.jit(lambda e: smoothing.first_order(None, theta, e, sigma, scale, value_and_grad=vg))(
        smoothing.perturbations(key_f, 16, layout.n_params, dtype=F64))
    zo = jax.jit(lambda e: smoothing.zeroth_order(f, theta, e, sigma, scale))(
        smoothing.perturbations(key_z, 512, layout.n_params, dtype=F64))
    se2 = lambda e: np.var(np.asarray(e.terms), 0, ddof=1) / e.terms.shape[0]  # noqa: E731
    z = (np.asarray(fo.grad) - np.asarray(zo.grad)) / np.sqrt(se2(fo) + se2(zo))
    active = np.abs(np.asarray(fo.grad)) > 0  # tents never reached in 0.15 s have zero gradient
    assert active.sum() >= 8
    assert np.all(np.abs(z[active]) < 4.5), z
    assert float(smoothing.cosine(fo.grad, zo.grad)) > 0.8
