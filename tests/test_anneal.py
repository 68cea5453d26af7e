"""The annealing schedules on cheap analytic objectives (the worm is tested in test_train)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from snakejax import anneal

D = 5
LO, HI = jnp.zeros(D), jnp.ones(D)
TARGET = jnp.linspace(0.2, 0.8, D)


def sphere(pop):
    """Maximum 0 at TARGET; candidates with x0 > 0.95 are 'blown up' (invalid, NaN score)."""
    score = -jnp.sum((pop - TARGET) ** 2, axis=-1)
    valid = pop[:, 0] < 0.95
    return jnp.where(valid, score, jnp.nan), valid


@pytest.mark.parametrize("cls", [anneal.RestartAnnealing, anneal.MetropolisAnnealing])
def test_schedule_bounds_monotone_best_and_determinism(cls):
    strat = cls(LO, HI)
    cfg = anneal.AnnealConfig(population=32, neighbour_scale=0.1)
    key = jax.random.PRNGKey(3)
    run = jax.jit(lambda k: anneal.anneal_scan(strat, cfg, sphere, k, 60))
    final, rec = run(key)
    r = np.asarray(rec.r)
    np.testing.assert_allclose(r, 0.99 ** np.arange(1, 61), rtol=1e-5)
    best = np.asarray(rec.best_score)
    assert np.all(np.diff(best) >= 0), "the best never gets worse"
    assert best[-1] > -0.02 and best[-1] > best[0]
    assert float(final.best_params[0]) < 0.95  # an invalid candidate never becomes the best
    assert int(final.evaluations) == 60 * 32
    # Every proposal stays in the box.
    state = strat.init(anneal.init_key(key), cfg)
    for i in range(5):
        pop = strat.ask(jax.random.PRNGKey(i), state, cfg)
        assert pop.shape == (32, D)
        assert bool(jnp.all((pop >= LO) & (pop <= HI)))
        state, _ = anneal.iteration(strat, cfg, sphere, key, state)
    # Deterministic given the seed; a different seed differs.
    again, rec2 = run(key)
    np.testing.assert_array_equal(np.asarray(again.best_params), np.asarray(final.best_params))
    other, _ = run(jax.random.PRNGKey(4))
    assert not np.array_equal(np.asarray(other.best_params), np.asarray(final.best_params))


def test_step_by_step_equals_scan_so_resume_is_exact():
    strat = anneal.RestartAnnealing(LO, HI)
    cfg = anneal.AnnealConfig(population=16)
    key = jax.random.PRNGKey(0)
    final, _ = anneal.anneal_scan(strat, cfg, sphere, key, 20)
    state = strat.init(anneal.init_key(key), cfg)
    step = jax.jit(lambda st: anneal.iteration(strat, cfg, sphere, key, st))
    for _ in range(20):
        state, _ = step(state)
    np.testing.assert_array_equal(np.asarray(state.best_params), np.asarray(final.best_params))


def test_config_vmaps_for_sweeps():
    strat = anneal.RestartAnnealing(LO, HI)
    cfgs = jax.vmap(lambda c, s: anneal.AnnealConfig(population=16, cooling=c, neighbour_scale=s))(
        jnp.array([0.9, 0.99]), jnp.array([0.02, 0.2])
    )
    final, rec = jax.jit(jax.vmap(lambda c: anneal.anneal_scan(strat, c, sphere, jax.random.PRNGKey(1), 10)))(cfgs)
    assert rec.r.shape == (2, 10)
    np.testing.assert_allclose(np.asarray(rec.r[:, -1]), [0.9**10, 0.99**10], rtol=1e-5)


def test_metropolis_accepts_worse_moves_when_hot():
    strat = anneal.MetropolisAnnealing(LO, HI)
    hot = anneal.AnnealConfig(population=64, temperature0=1e3, temperature_cooling=1.0)
    cold = anneal.AnnealConfig(population=64, temperature0=1e-9, temperature_cooling=1.0)
    key = jax.random.PRNGKey(2)

    def mean_score(cfg):
        _, rec = anneal.anneal_scan(strat, cfg, sphere, key, 40)
        return float(rec.mean[-1])

    assert mean_score(cold) > mean_score(hot)


def test_config_validation():
    with pytest.raises(ValueError, match="population"):
        anneal.AnnealConfig(population=0)
    with pytest.raises(ValueError, match="cooling"):
        anneal.AnnealConfig(cooling=1.5)


def test_config_takes_numpy_and_jax_scalars_and_checks_their_range():
    cfg = anneal.AnnealConfig(population=np.int64(8), cooling=np.float32(0.5), r0=jnp.float32(0.75))
    assert type(cfg.population) is int and cfg.population == 8
    np.testing.assert_allclose([float(cfg.cooling), float(cfg.r0)], [0.5, 0.75])
    for kwargs, words in ((dict(cooling=np.float32(2.0)), "cooling must lie in [0, 1], got 2.0"),
                          (dict(cooling=jnp.float32(1.5)), "cooling must lie in [0, 1], got 1.5"),
                          (dict(temperature_cooling=np.float64(-0.1)), "temperature_cooling must lie in [0, 1]"),
                          (dict(r0=float("nan")), "r0 must lie in [0, 1], got nan"),
                          (dict(neighbour_scale=np.array([0.1, 20.0])), "neighbour_scale must lie in [0, 10], got 20.0"),
                          (dict(population=np.int64(0)), "population must be a positive integer, got 0"),
                          (dict(population=8.0), "population must be a positive integer, got 8.0"),
                          (dict(population=True), "population must be a positive integer")):
        with pytest.raises(ValueError) as e:
            anneal.AnnealConfig(**kwargs)
        assert words in str(e.value) and "np." not in str(e.value), str(e.value)


@pytest.mark.parametrize("cls", [anneal.RestartAnnealing, anneal.MetropolisAnnealing])
def test_tell_checks_the_scores_against_the_asked_population(cls):
    strat, cfg = cls(LO, HI), anneal.AnnealConfig(population=8)
    state = strat.init(jax.random.PRNGKey(0), cfg)
    pop = strat.ask(jax.random.PRNGKey(1), state, cfg)
    scores, valid = sphere(pop)
    key = jax.random.PRNGKey(2)
    strat.tell(key, state, pop, scores, valid, cfg)  # the asked shapes are fine
    with pytest.raises(ValueError, match=r"scores must have shape \(8,\).*got \(7,\)"):
        strat.tell(key, state, pop, scores[:-1], valid, cfg)
    with pytest.raises(ValueError, match=r"scores must have shape \(8,\)"):
        jax.jit(lambda s: strat.tell(key, state, pop, s, valid, cfg))(scores[:-1])  # shapes are static: same check
    with pytest.raises(ValueError, match=r"valid must have shape \(8,\)"):
        strat.tell(key, state, pop, scores, valid[:-1], cfg)
    with pytest.raises(ValueError, match=r"population must be the \(8, D\) candidates"):
        strat.tell(key, state, pop[:-1], scores[:-1], valid[:-1], cfg)


@pytest.mark.parametrize("name", anneal.EVOLUTION_STRATEGIES)
def test_evolution_strategies_find_the_sphere_optimum_inside_the_box(name):
    """evosax CMA-ES / SNES behind the same ask/tell: proposals in the box, invalid candidates
    never the best, convergence on a box-constrained quadratic, deterministic scans."""
    pytest.importorskip("evosax")
    strat = anneal.make_strategy(name, LO, HI, population=16)
    cfg = anneal.AnnealConfig(population=16, sigma0=0.3)
    run = jax.jit(lambda k: anneal.anneal_scan(strat, cfg, sphere, k, 80))
    final, rec = run(jax.random.PRNGKey(1))
    again, _ = run(jax.random.PRNGKey(1))
    np.testing.assert_array_equal(final.best_params, again.best_params)
    best = np.asarray(rec.best_score)
    assert np.all(np.diff(best) >= 0) and best[-1] > -1e-3
    np.testing.assert_allclose(final.best_params, TARGET, atol=0.03)
    assert int(final.evaluations) == 80 * 16
    state = strat.init(anneal.init_key(jax.random.PRNGKey(0)), cfg)
    pop = strat.ask(jax.random.PRNGKey(2), state, cfg)
    assert pop.shape == (16, D) and bool(jnp.all((pop >= LO) & (pop <= HI)))
    with pytest.raises(ValueError, match="scores must have shape"):
        strat.tell(jax.random.PRNGKey(3), state, pop, jnp.zeros(15), jnp.ones(16, bool), cfg)
    with pytest.raises(ValueError, match="needs the population"):
        anneal.make_strategy(name, LO, HI)
    with pytest.raises(ValueError, match="sigma0"):
        anneal.AnnealConfig(sigma0=0.0)


@pytest.mark.parametrize("name", anneal.ALL_STRATEGIES)
def test_a_warm_start_is_where_the_search_begins(name):
    """``start``: annealing with r0 = 0 proposes neighbours of it, Metropolis chain 0 begins
    on it (the others a neighbour step away), an evolution strategy centres its first
    distribution on it; a start outside the box or of the wrong shape is refused."""
    if name in anneal.EVOLUTION_STRATEGIES:
        pytest.importorskip("evosax")
    start = jnp.asarray([0.1, 0.9, 0.3, 0.5, 0.7])
    config = anneal.AnnealConfig(population=16, r0=0.0, neighbour_scale=0.01, sigma0=0.01)
    strategy = anneal.make_strategy(name, LO, HI, population=16, start=start)
    state = strategy.init(jax.random.PRNGKey(0), config)
    pop = strategy.ask(jax.random.PRNGKey(1), state, config)
    assert pop.shape == (16, D)
    assert float(jnp.max(jnp.abs(pop - start))) < 0.06  # ~5 std of a 0.01 step
    assert float(jnp.std(pop)) > 1e-4  # not 16 copies of the start
    if name == "metropolis":
        np.testing.assert_array_equal(pop[0], start)
    cold = anneal.make_strategy(name, LO, HI, population=16)
    far = cold.ask(jax.random.PRNGKey(1), cold.init(jax.random.PRNGKey(0), config), config)
    assert float(jnp.max(jnp.abs(far - start))) > 0.1  # without a start: anywhere
    with pytest.raises(ValueError, match=r"start\[1\] = 1.5 is outside its bounds \[0, 1\]"):
        anneal.make_strategy(name, LO, HI, population=16, start=start.at[1].set(1.5))
    with pytest.raises(ValueError, match="start must be one candidate of shape"):
        anneal.make_strategy(name, LO, HI, population=16, start=start[:3])
    with pytest.raises(ValueError, match="NaN"):
        anneal.make_strategy(name, LO, HI, population=16, start=start.at[0].set(jnp.nan))


def test_numpy_float64_bounds_give_no_dtype_warning_without_x64():
    """A user's numpy bounds (float64) under JAX's default float32 become float32 arrays quietly:
    no "float64 is not available" warning from every ask/tell (a subprocess: the tests enable x64)."""
    import subprocess
    import sys

    code = ("import numpy as np, jax; from snakejax import anneal; "
            "s = anneal.RestartAnnealing(np.zeros(3), np.ones(3), start=np.full(3, 0.5)); "
            "c = anneal.AnnealConfig(population=4); st = s.init(jax.random.PRNGKey(0), c); "
            "p = s.ask(jax.random.PRNGKey(1), st, c); assert p.dtype == np.float32, p.dtype")
    out = subprocess.run([sys.executable, "-W", "error::UserWarning", "-c", code], capture_output=True, text=True,
                         env={k: v for k, v in __import__("os").environ.items() if k != "JAX_ENABLE_X64"})
    assert out.returncode == 0, out.stderr[-2000:]
