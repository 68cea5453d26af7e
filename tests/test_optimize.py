"""Every optimizer wrapper improves a simple analytic objective from every start, stays in the
box, charges its budget, and runs its starts as one vmapped batch (shapes (S, ...))."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from snakejax import anneal, optimize

F = jnp.float64
LO, HI = jnp.zeros(5, F), jnp.ones(5, F)
# The unconstrained minimum lies outside the box in two coordinates: the answer is on a bound.
C = jnp.array([0.3, 0.7, 1.4, -0.5, 0.5], F)
W = jnp.array([1.0, 2.0, 3.0, 1.0, 0.5], F)
COST = optimize.CostModel(value_steps=100.0, gradient_factor=3.0)


def loss(x, a):
    shift = 0.0 if a is None else a
    return jnp.sum(W * (x - C - shift) ** 2)


PROBLEM = optimize.Problem(loss=loss, lower=LO, upper=HI, cost=COST)
S = 3
X0 = PROBLEM.sample(jax.random.PRNGKey(0), S)
KEYS = jax.random.split(jax.random.PRNGKey(1), S)
BOX_MIN = float(loss(jnp.clip(C, 0, 1), None))


def _check(res, budget, slack=0.0):
    start = np.asarray(jax.vmap(lambda x: loss(x, None))(X0))
    assert res.params.shape == (S, 5) and res.loss.shape == (S,) and res.sim_steps.shape == (S,)
    p = np.asarray(res.params)
    assert np.all(p >= 0) and np.all(p <= 1)
    final = np.asarray(jax.vmap(lambda x: loss(x, None))(res.params))
    np.testing.assert_allclose(np.asarray(res.loss), final, rtol=1e-6, atol=1e-9)
    assert np.all(np.asarray(res.sim_steps) <= budget + slack)
    assert np.all(np.asarray(res.sim_steps) > 0)
    return start, final


GRADIENT_WRAPPERS = {
    "bfgs": lambda b: optimize.optimistix_minimise(PROBLEM, X0, b, "bfgs"),
    "ncg": lambda b: optimize.optimistix_minimise(PROBLEM, X0, b, "ncg"),
    "gd": lambda b: optimize.optimistix_minimise(PROBLEM, X0, b, "gd", learning_rate=2.0),
    "lbfgsb": lambda b: optimize.jaxopt_lbfgsb(PROBLEM, X0, b),
    "lbfgsb-sequential": lambda b: optimize.jaxopt_lbfgsb(PROBLEM, X0, b, vmap_starts=False),
    "pg": lambda b: optimize.jaxopt_projected_gradient(PROBLEM, X0, b, stepsize=0.1),
    "adam": lambda b: optimize.optax_adam(PROBLEM, X0, b, learning_rate=0.05),
}


BOX_NATIVE = ("lbfgsb", "lbfgsb-sequential", "pg", "adam")


@pytest.mark.parametrize("name", sorted(GRADIENT_WRAPPERS))
def test_gradient_wrappers_improve_and_respect_bounds(name):
    budget = 60 * COST.gradient()
    res = GRADIENT_WRAPPERS[name](budget)
    slack = 20 * COST.gradient() if name.startswith("lbfgsb") else 0.0  # the last line search may overrun
    start, final = _check(res, budget, slack)
    assert np.all(final < 0.6 * start), (name, start, final)
    if name in BOX_NATIVE:
        assert np.all(final < BOX_MIN + 0.05), (name, final, BOX_MIN)
    else:
        # The sigmoid reparametrisation reaches a bound only asymptotically, and a start near
        # the opposite bound (start 2 has x3 = 0.994, optimum 0) sits where sigmoid' ≈ 0.006.
        assert np.all(final[:2] < BOX_MIN + 0.05), (name, final, BOX_MIN)
    if name in ("lbfgsb", "lbfgsb-sequential", "pg"):  # box methods end on the active bounds
        np.testing.assert_allclose(np.asarray(res.params)[:, [2, 3]], np.tile([1.0, 0.0], (S, 1)), atol=1e-3)


def test_smoothed_adam_estimators_and_smoothed_problem():
    budget = 40 * COST.gradient(8)
    for est in ("first_order", "zeroth_order"):
        res = optimize.optax_adam(PROBLEM, X0, budget, key=jax.random.PRNGKey(2), learning_rate=0.05, estimator=est,
                                  sigma=0.02, n_samples=8)
        start, final = _check(res, budget)
        assert np.all(final < start) and np.all(final < BOX_MIN + 0.1), (est, final)
    eps = jax.random.normal(jax.random.PRNGKey(3), (4, 5), F)
    sp = optimize.smoothed_problem(PROBLEM, eps, 0.01)
    assert sp.samples == 4 and sp.gradient_cost() == 4 * PROBLEM.gradient_cost()
    res = optimize.jaxopt_lbfgsb(sp, X0, 30 * sp.gradient_cost())
    final = np.asarray(jax.vmap(lambda x: loss(x, None))(res.params))
    assert np.all(final < BOX_MIN + 0.05)
    assert np.all(np.asarray(res.n_gradients) % 4 == 0)


def test_zeroth_order_wrappers_improve_and_respect_bounds():
    budget = 400 * COST.value()
    cfg = anneal.AnnealConfig(population=16, neighbour_scale=0.05, cooling=0.9)
    results = [
        optimize.annealing(PROBLEM, KEYS, budget, "restart", config=cfg),
        optimize.annealing(PROBLEM, KEYS, budget, "metropolis", config=cfg),
        optimize.anneal_then_polish(PROBLEM, KEYS, budget, config=cfg),
    ]
    if optimize.evosax_available():
        results += [
            optimize.evosax_es(PROBLEM, X0, budget, "cma_es", key=jax.random.PRNGKey(4), population=8),
            optimize.evosax_es(PROBLEM, X0, budget, "open_es", key=jax.random.PRNGKey(4), population=8, std_init=0.05),
        ]
    for res in results:
        start, final = _check(res, budget)
        assert np.all(final < 0.6 * start), (res.method, start, final)
        if res.method != "evosax-open-es":  # a fixed-σ ES with Adam steps: slower, still improving
            assert np.all(final < BOX_MIN + 0.3), (res.method, final)
    hybrid = results[2]
    assert hybrid.method.startswith("hybrid-anneal-restart")
    assert np.all(np.asarray(hybrid.n_gradients) > 0)


def test_minimise_entry_point_runs_every_method_by_name():
    """``optimize.minimise(problem, name, budget, ...)`` is the one entry over the METHODS table:
    the same answers as the wrappers it names, starts drawn from the key when not given."""
    budget = 60 * COST.gradient()
    direct = optimize.optimistix_minimise(PROBLEM, X0, budget, "bfgs")
    via = optimize.minimise(PROBLEM, "bfgs", budget, x0=X0)
    np.testing.assert_array_equal(np.asarray(via.params), np.asarray(direct.params))
    drawn = optimize.minimise(PROBLEM, "lbfgsb", budget, key=jax.random.PRNGKey(3), n_starts=2)
    assert drawn.params.shape == (2, 5) and np.all(np.asarray(drawn.loss) < BOX_MIN + 0.05)
    ann = optimize.minimise(PROBLEM, "anneal-restart", 50 * COST.value() * 16, key=jax.random.PRNGKey(4), n_starts=2,
                            config=optimize.anneal.AnnealConfig(population=16))
    assert ann.method == "anneal-restart" and ann.params.shape == (2, 5)
    assert set(optimize.METHODS) >= {"bfgs", "lbfgsb", "adam", "anneal-restart", "anneal-metropolis", "cma-es"}
    with pytest.raises(ValueError, match="unknown method"):
        optimize.minimise(PROBLEM, "newton", budget, x0=X0)
    with pytest.raises(ValueError, match="PRNG key"):
        optimize.minimise(PROBLEM, "anneal-restart", budget)
    with pytest.raises(ValueError, match="draws its own starts"):
        optimize.minimise(PROBLEM, "anneal-restart", budget, x0=X0, key=jax.random.PRNGKey(0))


@pytest.mark.skipif(optimize.evosax_available(), reason="evosax is installed")
def test_evosax_missing_is_reported():
    with pytest.raises(ImportError, match="evosax"):
        optimize.evosax_es(PROBLEM, X0, 1e5, key=jax.random.PRNGKey(0))


def test_per_start_args_and_budget_accounting():
    shifts = jnp.array([0.0, -0.1, 0.1], F)
    x_mid = 0.25 + 0.5 * X0  # away from the bounds, where the sigmoid is not saturated
    res = optimize.optimistix_minimise(PROBLEM, x_mid, 40 * COST.gradient(), "bfgs", args=shifts)
    target = np.clip(np.asarray(C)[None] + np.asarray(shifts)[:, None], 0, 1)
    np.testing.assert_allclose(np.asarray(res.params)[:, [0, 1, 4]], target[:, [0, 1, 4]], atol=1e-3)
    assert np.all(np.asarray(res.params)[:, 2] > 0.95) and np.all(np.asarray(res.params)[:, 3] < 0.05)
    steps = np.asarray(res.n_gradients) * COST.gradient() + np.asarray(res.n_values) * COST.value()
    np.testing.assert_allclose(np.asarray(res.sim_steps), steps)
    assert np.all(np.asarray(res.n_values) == 1)  # the final loss is re-evaluated and charged


def test_boundary_errors():
    with pytest.raises(ValueError, match="shape"):
        optimize.optimistix_minimise(PROBLEM, X0[0], 1e4)
    with pytest.raises(ValueError, match="inside the problem's box"):
        optimize.optimistix_minimise(PROBLEM, X0 + 2.0, 1e4)
    with pytest.raises(ValueError, match="does not pay"):
        optimize.optimistix_minimise(PROBLEM, X0, 10.0)
    with pytest.raises(ValueError, match="solver"):
        optimize.optimistix_minimise(PROBLEM, X0, 1e4, "newton")
    with pytest.raises(ValueError, match="estimator"):
        optimize.optax_adam(PROBLEM, X0, 1e4, estimator="second_order")
    with pytest.raises(ValueError, match="key"):
        optimize.optax_adam(PROBLEM, X0, 1e4, estimator="zeroth_order")
    with pytest.raises(ValueError, match="stepsize"):
        optimize.jaxopt_projected_gradient(PROBLEM, X0, 1e4, stepsize=0.0)
    with pytest.raises(ValueError, match="strategy"):
        optimize.annealing(PROBLEM, KEYS, 1e4, "quench")
    with pytest.raises(ValueError, match="lower < upper"):
        optimize.Problem(loss=loss, lower=HI, upper=LO, cost=COST)
    with pytest.raises(ValueError, match="value_steps"):
        optimize.CostModel(value_steps=0.0)
    with pytest.raises(ValueError, match="fraction"):
        optimize.anneal_then_polish(PROBLEM, KEYS, 1e4, fraction=1.0)
