"""Gradients of the objective: reverse (plain and checkpointed) and forward mode agree with each
other and with central finite differences on a short, smooth horizon in float64.

A 3-segment worm (2 muscles, 19 parameters) keeps the four compilations to ~30 s; the
slow test repeats the check on the default 10-segment worm.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax import gradients
from snakejax.control.gait import GaitConfig
from snakejax.task.objective import ObjectiveConfig, horizon_steps

F64 = jnp.float64
DT = 2e-3
SMOOTH = ObjectiveConfig(gait=GaitConfig(march_time=0.2, max_pause=0.1, pause="pd", switching="smooth", blend_time=0.05), n_cycles=1)


def _setup(n_segments):
    spec = sj.WormSpec(n_segments=n_segments, n_muscles=min(3, n_segments - 1))
    system = sj.make_system(spec, dtype=F64)
    layout = sj.ControllerLayout(n_muscles=spec.n_muscles)
    theta = np.clip(0.5 + 0.35 * np.random.default_rng(0).standard_normal(layout.n_params), 0.05, 0.95)
    # A period (s) with no tent node on a sample time: the torque is piecewise linear in
    # the phase t/T, so the objective has a kink in T wherever a sample's phase crosses a
    # node (every ~1e-4 s of T here); T = 0.45 would put all nodes on multiples of dt.
    theta[-1] = 0.4537
    return system, layout, jnp.asarray(theta, F64)


def _check_worm(n_segments, n_dirs=None):
    system, layout, theta = _setup(n_segments)
    n = horizon_steps(SMOOTH, DT)

    def f(th):
        return sj.rollout(system, th, DT, n, layout, SMOOTH).surrogate

    def grads(th):
        rev = gradients.rollout_value_and_grad(system, th, DT, n, layout, SMOOTH, mode="reverse", checkpoint_every=None)
        ck = gradients.rollout_value_and_grad(system, th, DT, n, layout, SMOOTH, mode="reverse", checkpoint_every=16)
        fwd = gradients.rollout_value_and_grad(system, th, DT, n, layout, SMOOTH, mode="forward")
        # Each step rematerialised (the gradient kernel's scheme: no per-step residuals), alone
        # and inside checkpointed blocks.
        steps = [jax.grad(lambda x, k=k: sj.rollout(system, x, DT, n, layout, SMOOTH, checkpoint_every=k,
                                                    remat_steps=True).surrogate)(th) for k in (None, 16)]
        return rev, ck, fwd, steps

    (o_rev, g_rev), (o_ck, g_ck), (o_fwd, g_fwd), g_steps = jax.jit(grads)(theta)
    assert bool(o_rev.valid) and not bool(o_rev.fell)
    value = float(f(theta))
    for o in (o_rev, o_ck, o_fwd):
        np.testing.assert_allclose(float(o.surrogate), value, rtol=1e-12)
    # Checkpointing recomputes the same operations: equal up to rounding.
    np.testing.assert_allclose(g_ck, g_rev, rtol=1e-9, atol=1e-12 * np.abs(g_rev).max())
    for g in g_steps:
        np.testing.assert_allclose(g, g_rev, rtol=1e-9, atol=1e-12 * np.abs(g_rev).max())
    np.testing.assert_allclose(g_fwd, g_rev, rtol=1e-7, atol=1e-9 * np.abs(g_rev).max())
    # Central differences along every coordinate (or n_dirs random directions).
    P = layout.n_params
    dirs = np.eye(P) if n_dirs is None else np.random.default_rng(1).standard_normal((n_dirs, P))
    h = 1e-6
    pts = np.concatenate([np.asarray(theta) + h * dirs, np.asarray(theta) - h * dirs])
    vals = np.asarray(jax.jit(jax.vmap(f))(jnp.asarray(pts)))
    fd = (vals[: len(dirs)] - vals[len(dirs):]) / (2 * h)
    ad = dirs @ np.asarray(g_rev)
    scale = np.abs(ad).max()
    np.testing.assert_allclose(fd, ad, rtol=1e-4, atol=1e-5 * scale)
    assert scale > 1e-3  # the check is not vacuous


@pytest.mark.slow  # ~2 min; gradient vs JAX reverse mode vs differences stays in test_kernel
def test_reverse_forward_checkpoint_and_finite_differences_agree():
    _check_worm(3)


@pytest.mark.slow  # ~4 min; batch independence of the engine is in test_engine
def test_batched_gradients_are_each_candidates_own():
    """A (B, P) batch is one engine program: one reverse sweep of the summed target gives every
    candidate its own gradient, and forward mode pushes the basis through every lane."""
    system, layout, theta = _setup(3)
    other = jnp.clip(theta[::-1], 0.05, 0.95).at[-1].set(0.6123)
    batch = jnp.stack([theta, other])
    n = horizon_steps(SMOOTH, DT)
    for mode in gradients.MODES:
        out, g = gradients.rollout_value_and_grad(system, batch, DT, n, layout, SMOOTH, mode=mode, checkpoint_every=16)
        assert g.shape == batch.shape and out.surrogate.shape == (2,)
        for i in range(2):
            o1, g1 = gradients.rollout_value_and_grad(system, batch[i], DT, n, layout, SMOOTH, mode=mode,
                                                      checkpoint_every=16)
            np.testing.assert_allclose(float(out.surrogate[i]), float(o1.surrogate), rtol=1e-12)
            np.testing.assert_allclose(g[i], g1, rtol=1e-9, atol=1e-12 * float(np.abs(g1).max()))
    assert not np.allclose(g[0], g[1])  # different candidates, different gradients


@pytest.mark.slow
def test_default_worm_gradients_match_finite_differences():
    _check_worm(10, n_dirs=6)


def test_value_and_grad_modes_on_an_analytic_function():
    A = jnp.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.3], [0.0, 0.3, 3.0]])
    b = jnp.array([1.0, -2.0, 0.5])

    def f(x):
        return 0.5 * x @ A @ x + b @ x + jnp.sin(x[0])

    x = jnp.array([0.3, -0.7, 1.1])
    exact = A @ x + b + jnp.array([jnp.cos(x[0]), 0.0, 0.0])
    for mode in gradients.MODES:
        v, g = gradients.value_and_grad(f, x, mode=mode)
        np.testing.assert_allclose(v, f(x), rtol=1e-14)
        np.testing.assert_allclose(g, exact, rtol=1e-13)
        (v2, aux), g2 = gradients.value_and_grad(lambda y: (f(y), {"twice": 2 * f(y)}), x, mode=mode, has_aux=True)
        np.testing.assert_allclose(aux["twice"], 2 * f(x), rtol=1e-14)
        np.testing.assert_allclose(g2, exact, rtol=1e-13)


def test_boundary_errors():
    with pytest.raises(ValueError, match="mode"):
        gradients.value_and_grad(jnp.sum, jnp.ones(3), mode="sideways")
    with pytest.raises(ValueError, match="flat"):
        gradients.value_and_grad(jnp.sum, jnp.ones((2, 3)))
    system, layout, theta = _setup(3)
    with pytest.raises(ValueError, match="target"):
        gradients.objective(system, DT, 10, layout, SMOOTH, target="happiness")
    with pytest.raises(ValueError, match="checkpoint_every"):
        gradients.objective(system, DT, 10, layout, SMOOTH, checkpoint_every=0)
    with pytest.raises(ValueError, match="record_every cannot be combined"):
        sj.rollout(system, theta, DT, 10, layout, SMOOTH, record_every=5, remat_steps=True)
    assert gradients.auto_checkpoint(7508) == 86
    assert gradients.mode_cost("reverse") == gradients.REVERSE_COST
    assert gradients.DEFAULT_MODE in gradients.MODES


@pytest.mark.slow
def test_measure_cost_records():
    system, layout, _ = _setup(3)
    thetas = layout.sample(jax.random.PRNGKey(0), (2,), dtype=F64)
    recs = gradients.measure_cost(system, thetas, DT, 60, layout, SMOOTH, repeats=1)
    assert [r.name for r in recs] == ["value", "reverse", "reverse-checkpoint", "forward"]
    assert recs[0].ratio == 1.0 and all(r.seconds > 0 and r.temp_bytes >= 0 for r in recs)
    # Checkpointing stores fewer states than plain reverse mode.
    assert recs[2].temp_bytes < recs[1].temp_bytes
