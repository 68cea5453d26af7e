"""Transformations (jit, vmap, grad), dtypes, bad input and blow-up detection."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj

F64 = jnp.float64
PHASE = jnp.arange(9) * 0.8


# vmap turns the engine's materialisation barriers (a ``lax.cond`` each) into selects, which
# makes a vmapped program of the default worm compile for minutes; the vmap tests use this
# small worm (a vmap of the engine is for flexibility: a native batch is the fast path).
SMALL = sj.WormSpec(n_segments=3, n_muscles=2)


def wave(amplitude, phase=PHASE):
    """Travelling-wave torques ``t (*batch) -> (nj, *batch)`` (amplitude scalar or (*batch))."""
    phase = jnp.reshape(phase, jnp.shape(phase) + (1,) * jnp.ndim(amplitude))
    return lambda t: amplitude * jnp.sin(2 * jnp.pi * t / 0.7 - phase)


def test_spec_validation_and_variants():
    spec = sj.WormSpec(n_segments=6, n_muscles=2)
    assert spec.n_joints == 5 and spec.n_dof == 11
    assert spec.muscle_matrix().shape == (5, 2)
    np.testing.assert_array_equal(sj.WormSpec().muscle_matrix().sum(0), [3, 3, 3])
    np.testing.assert_array_equal(np.argmax(sj.WormSpec().muscle_matrix(), 1), [0, 0, 0, 1, 1, 1, 2, 2, 2])
    assert sj.WormSpec().contact_points().shape == (8, 3)
    assert sj.WormSpec(contact_grid=3).contact_points().shape == (26, 3)
    for kwargs, word in [
        (dict(n_segments=1), "n_segments"),
        (dict(side=0.0), "side"),
        (dict(mass=-1.0), "mass"),
        (dict(side=float("nan")), "side"),
        (dict(n_muscles=20), "n_muscles"),
        (dict(joint_axes=((0, 1, 0),)), "joint_axes"),
        (dict(muscle_map=((1.0,),)), "muscle_map"),
        (dict(hinge_height=2.0), "hinge_height"),
        (dict(joint_damping=-1.0), "joint_damping"),
    ]:
        with pytest.raises(ValueError, match=word):
            sj.WormSpec(**kwargs)
    with pytest.raises(ValueError, match="friction_model"):
        sj.ContactParams(friction_model="magic")
    with pytest.raises(ValueError, match="stiffness"):
        sj.ContactParams(stiffness=-5.0)


def test_bad_simulation_input_is_named():
    system = sj.make_system(dtype=F64)
    s0 = sj.initial_state(system)
    zeros = lambda t: jnp.zeros(9)  # noqa: E731
    with pytest.raises(ValueError, match="dt"):
        sj.simulate(system, s0, zeros, -1e-3, 10)
    with pytest.raises(ValueError, match="dt"):
        sj.simulate(system, s0, zeros, 0.0, 10)
    with pytest.raises(ValueError, match="n_steps"):
        sj.simulate(system, s0, zeros, 1e-3, 0)
    with pytest.raises(ValueError, match="stride"):
        sj.simulate(system, s0, zeros, 1e-3, 10, stride=3)
    with pytest.raises(ValueError, match="shape"):
        sj.simulate(system, s0, jnp.zeros((10, 8)), 1e-3, 10)
    with pytest.raises(ValueError, match="NaN"):
        sj.simulate(system, s0, jnp.full((10, 9), jnp.nan), 1e-3, 10)
    bad = eqx.tree_at(lambda s: s.q, s0, s0.q.at[2].set(jnp.nan))
    with pytest.raises(ValueError, match="State.q"):
        sj.simulate(system, bad, zeros, 1e-3, 10)
    bad = eqx.tree_at(lambda s: s.q, s0, jnp.zeros(4))
    with pytest.raises(ValueError, match="State.q"):
        sj.simulate(system, bad, zeros, 1e-3, 10)
    bad = eqx.tree_at(lambda s: s.quat, s0, 2 * s0.quat)
    with pytest.raises(ValueError, match="quat"):
        sj.simulate(system, bad, zeros, 1e-3, 10)
    with pytest.raises(ValueError, match="method"):
        sj.simulate(system, s0, zeros, 1e-3, 10, method="euler")


def test_blow_up_is_detected_and_frozen():
    """An absurdly stiff contact at a large dt explodes: flagged, with a finite frozen state
    (a 3-segment worm: the check is the same for any length, and compiles faster)."""
    system = sj.make_system(SMALL, contact=sj.ContactParams(stiffness=1e7, damping=0.0), dtype=F64)
    s0 = sj.initial_state(system, clearance=0.2)
    traj = sj.simulate(system, s0, lambda t: jnp.zeros(SMALL.n_joints), 1e-2, 200, stride=10)
    assert bool(traj.blew_up)
    assert np.isfinite(float(traj.blowup_time)) and float(traj.blowup_time) <= 2.0
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(traj.final))
    with pytest.raises(FloatingPointError, match="blew up"):
        traj.raise_if_blew_up()
    plain = sj.make_system(SMALL, dtype=F64)
    ok = sj.simulate(plain, sj.initial_state(plain), lambda t: jnp.zeros(SMALL.n_joints), 2e-3, 20)
    assert not bool(ok.blew_up) and float(ok.blowup_time) == np.inf
    ok.raise_if_blew_up()


def _final_x(system, s0, amplitude, n=100, dt=2e-3):
    traj = sj.simulate(system, s0, wave(amplitude, PHASE[: system.spec.n_joints]), dt, n, stride=n)
    return sj.center_of_mass(system, traj.final)[0]


@pytest.mark.slow  # ~40 s; batch-last equals vmap stays in test_native_batch_equals_vmap_over_single_candidates
def test_vmap_over_programs_states_and_parameters_matches_loop():
    system = sj.make_system(SMALL, dtype=F64)
    # Over programs and initial states (batch () inside the vmap) against a loop of single runs.
    amps = jnp.array([20.0, 20.0, 0.0, 10.0])
    states = jax.vmap(lambda x: sj.initial_state(system, x=x))(jnp.array([0.0, 3.0, 0.0, 1.0]))
    assert states.pos.shape == (4, 3)  # vmap stacks on axis 0
    batched = jax.jit(jax.vmap(lambda s, a: _final_x(system, s, a)))(states, amps)
    single = jax.jit(lambda s, a: _final_x(system, s, a))
    for i in range(4):
        s_i = jax.tree_util.tree_map(lambda x, i=i: x[i], states)
        assert s_i.batch_shape == ()
        assert float(single(s_i, amps[i])) == pytest.approx(float(batched[i]), abs=1e-12)
    assert float(batched[1] - batched[0]) == pytest.approx(3.0, abs=1e-9)  # flat ground: translation invariant
    assert abs(float(batched[3] - 1.0 - batched[2])) > 1e-4  # the program matters
    # Over model / terrain parameters: a stack of systems with different slope and stiffness,
    # against the same model built with constants (folded at trace time).  Traced parameters
    # fold nothing, so this program is the largest: a two-segment worm.
    tiny = sj.WormSpec(n_segments=2, n_muscles=1)
    systems = jax.vmap(
        lambda s, k: sj.make_system(tiny, terrain=sj.Plane(s), contact=sj.ContactParams(stiffness=k), dtype=F64)
    )(jnp.array([0.0, 0.2]), jnp.array([1e4, 2e4]))
    out = jax.jit(jax.vmap(lambda sy: _final_x(sy, sj.initial_state(sy), 20.0)))(systems)
    sloped = sj.make_system(tiny, terrain=sj.Plane(0.2), contact=sj.ContactParams(stiffness=2e4), dtype=F64)
    ref = jax.jit(lambda: _final_x(sloped, sj.initial_state(sloped), 20.0))()
    assert float(out[1]) == pytest.approx(float(ref), abs=1e-9)
    assert abs(float(out[1] - out[0])) > 1e-3  # the slope matters


@pytest.mark.slow  # ~33 s; the batch-vs-single bits are also checked in test_engine.py (float64) and test_evaluate.py
def test_native_batch_equals_vmap_over_single_candidates():
    """A batch (B,) in one elementwise program (state, program and dt per candidate, batch
    last) equals ``vmap`` of the single-worm (batch ()) simulation over the same candidates."""
    system = sj.make_system(SMALL, terrain=sj.Plane(0.1), dtype=F64)
    nj, B, n = SMALL.n_joints, 3, 100
    phase = PHASE[:nj]
    rng = np.random.default_rng(3)
    q = rng.uniform(-0.6, 0.6, (nj, B))
    states = sj.initial_state(system, q=q, batch_shape=(B,))
    assert states.q.shape == (nj, B) and states.anchor.shape == (3, 3, 8, B)
    amps = jnp.array([0.0, 10.0, 25.0])
    dts = jnp.array([2e-3, 1.5e-3, 1e-3])
    native = jax.jit(lambda s, dt: sj.simulate(system, s, wave(amps, phase), dt, n, stride=10))(states, dts)
    assert native.final.batch_shape == (B,) and native.states.q.shape == (10, nj, B)

    def one(s, a, dt):
        assert s.batch_shape == ()
        return sj.simulate(system, s, wave(a, phase), dt, n, stride=10)

    # State leaves carry the batch last: vmap over axis -1 in and out (the records' too).
    vmapped = jax.jit(jax.vmap(one, in_axes=(-1, 0, 0), out_axes=-1))(states, amps, dts)
    for name in ("pos", "quat", "vel", "q", "qd", "anchor", "time"):
        for a, b in ((native.final, vmapped.final), (native.states, vmapped.states)):
            x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
            assert x.shape == y.shape, name
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(native.max_depth, vmapped.max_depth, rtol=1e-12)
    assert float(np.min(native.max_depth)) > 0  # on the ground
    np.testing.assert_array_equal(native.blew_up, vmapped.blew_up)
    np.testing.assert_allclose(native.final.time, n * np.asarray(dts), rtol=1e-12)
    assert np.ptp(np.asarray(native.final.pos[0])) > 1e-3  # the candidates really differ


def test_float32_runs_and_agrees_with_float64():
    """The engine in float32 follows float64 over 100 contact steps of a travelling wave (a
    3-segment worm; the default worm's float32 engine is checked against float64 in
    tests/test_kernel.py)."""
    final = {}
    for dtype in (jnp.float32, F64):
        system = sj.make_system(SMALL, dtype=dtype)
        final[dtype] = sj.simulate(system, sj.initial_state(system), wave(20.0, PHASE[: SMALL.n_joints]), 2e-3, 100,
                                   stride=100).final
    f32, f64 = final[jnp.float32], final[F64]
    assert f32.q.dtype == f32.pos.dtype == jnp.float32
    assert np.abs(np.asarray(f64.q)).max() > 0.1  # the joints really moved
    np.testing.assert_allclose(np.asarray(f32.q, np.float64), np.asarray(f64.q), rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(f32.pos, np.float64), np.asarray(f64.pos), rtol=0, atol=1e-5)


# Reverse mode through the unrolled engine compiles slowly for the default worm (about 3x the
# forward program); the gradient checks run the same code on a 5-segment worm.
GRAD_SPEC = sj.WormSpec(n_segments=5, n_muscles=2)


@pytest.mark.slow  # ~45 s; the ground-contact case below stays in the default suite
def test_gradient_matches_central_differences_in_air():
    """d(final COM height)/d(torque amplitude) for a worm tumbling in the air (smooth)."""
    system = sj.make_system(GRAD_SPEC, dtype=F64)
    s0 = sj.initial_state(system, clearance=5.0)

    @jax.jit
    def f(a):
        traj = sj.simulate(system, s0, wave(a, PHASE[: GRAD_SPEC.n_joints]), 2e-3, 100, stride=100)
        kin = sj.forward_kinematics(system, traj.final)
        return kin.p[-1][2] + kin.p[0][0]

    g = float(jax.jit(jax.grad(f))(15.0))
    h = 1e-4
    fd = float((f(15.0 + h) - f(15.0 - h)) / (2 * h))
    assert g == pytest.approx(fd, rel=1e-6)
    assert abs(g) > 1e-3


@pytest.mark.parametrize("model", ["anchor", pytest.param("velocity", marks=pytest.mark.slow)])
def test_gradient_matches_central_differences_on_ground(model):
    """Short-horizon COM advance on the ground, both friction models."""
    system = sj.make_system(GRAD_SPEC, contact=sj.ContactParams(friction_model=model), dtype=F64)
    s0 = sj.initial_state(system)
    vg = jax.jit(jax.value_and_grad(lambda a: _final_x(system, s0, a, n=60)))  # one program for both
    g = float(vg(20.0)[1])
    h = 1e-5
    fd = float((vg(20.0 + h)[0] - vg(20.0 - h)[0]) / (2 * h))
    assert np.isfinite(g) and abs(g) > 1e-6
    assert g == pytest.approx(fd, rel=1e-3, abs=1e-7)


def test_gradient_finite_at_rest_state():
    """Norms at zero (quaternion exponential, friction direction) give finite gradients."""
    system = sj.make_system(GRAD_SPEC, dtype=F64)  # the worm's length does not matter here
    s0 = sj.initial_state(system)

    def f(vel):
        st = eqx.tree_at(lambda s: s.vel, s0, vel)
        return jnp.sum(sj.step(system, st, jnp.zeros(GRAD_SPEC.n_joints), 2e-3).pos)

    g = jax.grad(f)(jnp.zeros(6))
    assert np.all(np.isfinite(np.asarray(g)))


def test_float32_clock_does_not_drift():
    """The clock is t0 + k·dt from a step counter: summing dt = 0.5 ms in float32 would be
    ~6 ms (12 steps) late after 10 s, enough to drop the objective's last gait cycle."""
    spec = sj.WormSpec(n_segments=2, n_muscles=1)
    system = sj.make_system(spec, dtype=jnp.float32)
    n, dt = 20000, 5e-4
    traj = jax.jit(lambda s: sj.simulate(system, s, jnp.zeros((n, spec.n_joints), jnp.float32), dt, n, stride=n))(
        sj.initial_state(system)
    )
    assert traj.final.time.dtype == jnp.float32
    assert abs(float(traj.final.time) - n * dt) <= 2e-6
