"""Model variations: the factors equal the model they stand for, per candidate, in both engines."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax.engine import evaluate as ev
from snakejax.kernel import build
from snakejax.model.variation import NAMED_RANGES, SHIPPED_RANGES, ModelRanges, ModelVariation, check_factors

needs_kernel = pytest.mark.skipif(not build.enabled() or build.compiler() is None,
                                  reason="the fused kernel is disabled or has no C++ compiler")

LAYOUT = sj.ControllerLayout(n_muscles=3)


def _thetas(n, seed=0):
    return np.asarray(LAYOUT.sample(jax.random.PRNGKey(seed), (n,)), np.float64)


def _roll(system, n=600, batch=(), torque=None):
    state = sj.initial_state(system)
    if batch:
        state = sj.broadcast_state(state, batch)
    f = system.dtype
    amp = 8.0 if torque is None else torque

    def program(t):
        return amp * jnp.stack([jnp.sin(6.0 * t + 0.7 * j) for j in range(system.spec.n_joints)])

    return sj.simulate(system, state, sj.TimeFunction(program), jnp.asarray(1e-3, f), n).final


def _close(a, b, rtol):
    for name in ("pos", "quat", "q", "qd", "vel"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol, err_msg=name)


def test_mass_factor_is_heavier_segments():
    """Mass m× as every force but gravity over m equals a worm of m× heavier segments."""
    spec = sj.WormSpec()
    heavy = sj.make_system(sj.WormSpec(mass=1.7 * spec.mass), dtype="float64")
    varied = sj.make_system(spec, dtype="float64", variation=ModelVariation(mass=1.7))
    _close(_roll(heavy, torque=8.0), _roll(varied, torque=8.0), 1e-9)


def test_ground_and_torque_factors_equal_the_changed_model():
    """Stiffness, damping and friction factors are the ground law with those constants; a
    torque factor of 2 is the program doubled, bit for bit (powers of two)."""
    c0 = sj.ContactParams()
    changed = sj.ContactParams(stiffness=0.5 * float(c0.stiffness), damping=0.25 * float(c0.damping), friction=0.5,
                               tangential_stiffness=0.5 * float(c0.tangential_stiffness),
                               tangential_damping=0.25 * float(c0.tangential_damping))
    plain = _roll(sj.make_system(contact=changed), torque=16.0)
    varied = _roll(sj.make_system(variation=ModelVariation(stiffness=0.5, damping=0.25, friction=0.5, torque=2.0)),
                   torque=8.0)
    for name in ("pos", "quat", "q", "qd", "vel"):
        np.testing.assert_array_equal(np.asarray(getattr(plain, name)), np.asarray(getattr(varied, name)), err_msg=name)


def test_a_factor_changes_the_rollout():
    """Per-candidate factors in one batched simulation: each property moves the motion."""
    fac = np.ones((6, 5))
    fac[np.arange(1, 6), np.arange(5)] = 0.6  # candidate i + 1 varies factor i
    system = sj.make_system(variation=ModelVariation.from_array(fac))
    q = np.asarray(_roll(system, batch=(6,)).q)
    for i in range(1, 6):
        assert not np.array_equal(q[:, 0], q[:, i]), i


@pytest.mark.parametrize("engine", ["jax", pytest.param("kernel", marks=needs_kernel)])
def test_per_candidate_factors(engine):
    """Each lane runs its own model: a batch with factors equals each candidate scored alone
    with its row, ones equal no variation, bit for bit."""
    th = _thetas(6, seed=3)
    fac = SHIPPED_RANGES.draw(np.random.default_rng(1), 6)
    kw = dict(n_steps=500, engine=engine, dtype="float32")
    nominal = ev.evaluate(th, **kw)
    ones = ev.evaluate(th, variation=np.ones(5), **kw)
    batch = ev.evaluate(th, variation=fac, **kw)
    np.testing.assert_array_equal(np.asarray(nominal.distance), np.asarray(ones.distance))
    assert not np.array_equal(np.asarray(nominal.distance), np.asarray(batch.distance))
    for i in (0, 4):
        alone = ev.evaluate(th[i], variation=fac[i], **kw)
        assert float(alone.distance) == float(batch.distance[i])
    rev = ev.evaluate(th[::-1], variation=fac[::-1], **kw)
    np.testing.assert_array_equal(np.asarray(rev.distance)[::-1], np.asarray(batch.distance))


@needs_kernel
def test_engines_agree_on_a_varied_model():
    th = _thetas(3, seed=5)
    fac = np.array([[0.1, 0.8, 0.7, 1.2, 0.9], [1.0, 1.0, 1.3, 0.8, 1.1], [0.03, 1.2, 1.0, 1.0, 0.8]])
    kw = dict(n_steps=300, dtype="float64", variation=fac)
    a, b = ev.evaluate(th, engine="jax", **kw), ev.evaluate(th, engine="kernel", **kw)
    np.testing.assert_allclose(np.asarray(a.distance), np.asarray(b.distance), rtol=1e-7, atol=1e-9)


def test_ranges_draw_and_parse():
    r = ModelRanges.parse("stiffness=0.02:1,torque=0.8:1.2,friction=0.9")
    assert r.stiffness == (0.02, 1.0) and r.torque == (0.8, 1.2) and r.friction == (0.9, 0.9) and r.mass == (1, 1)
    assert ModelRanges.parse(r.text()) == r
    assert ModelRanges.parse("none").is_nominal and ModelRanges.parse("shipped") == SHIPPED_RANGES
    assert set(NAMED_RANGES) == {"none", "shipped"}
    d = SHIPPED_RANGES.draw(np.random.default_rng(0), 4000)
    k, c = d[:, 0], d[:, 1]
    assert k.min() >= 0.02 and k.max() <= 1.0 and abs(np.median(np.log(k)) - 0.5 * np.log(0.02)) < 0.1
    ratio = c / np.sqrt(k)
    assert ratio.min() >= 0.5 and ratio.max() <= 1.5
    for i, name in ((2, "friction"), (3, "mass"), (4, "torque")):
        lo, hi = getattr(SHIPPED_RANGES, name)
        assert lo <= d[:, i].min() and d[:, i].max() <= hi
    np.testing.assert_array_equal(ModelRanges().draw(np.random.default_rng(0), 3), np.ones((3, 5)))


@pytest.mark.parametrize("text, msg", [
    ("stiff=0.1:1", "is not name=lo:hi"),
    ("stiffness=1:0.1", "lo <= hi"),
    ("mass=0:1", "must be > 0"),
    ("torque=a:b", "needs numbers"),
    ("mass=1:2,mass=1:3", "given twice"),
    ("friction=-1:1", ">= 0"),
])
def test_bad_ranges(text, msg):
    with pytest.raises(ValueError, match=msg):
        ModelRanges.parse(text)


def test_bad_factors():
    with pytest.raises(ValueError, match=r"shape \(3, 5\)"):
        check_factors(np.ones((2, 5)), 3)
    with pytest.raises(ValueError, match="mass must be finite and > 0"):
        check_factors(np.array([1, 1, 1, 0, 1.0]), 2)
    with pytest.raises(ValueError, match="stiffness must be finite"):
        check_factors(np.array([np.nan, 1, 1, 1, 1.0]), 2)
    with pytest.raises(ValueError, match=r"shape \(4, 5\)"):
        ev.evaluate(_thetas(4), n_steps=10, engine="jax", variation=np.ones((4, 4)))
