"""The batch-last SoA engine (issue 7) against the reference vmapped simulator."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from snakejax.model.terrain import Plane

import snakejax as sj
from snakejax.physics import soa
from snakejax.control.controller import ControllerLayout, lee2009
from snakejax.control.gait import GaitConfig
from snakejax.physics.kinematics import forward_kinematics, point_positions
from snakejax.task.objective import ObjectiveConfig, rollout

F64 = jnp.float64
FIELDS = ("pos", "quat", "vel", "q", "qd", "anchor", "time")


def _batch(system, B, seed, clearance=0.02, qmax=1.2, vel_scale=0.5):
    """B different states: random bends, base velocities, slightly above the terrain."""
    rng = np.random.default_rng(seed)
    s0 = sj.initial_state(system, clearance=clearance)
    nj = system.spec.n_joints
    states = jax.tree_util.tree_map(lambda x: jnp.stack([x] * B), s0)
    states = eqx.tree_at(lambda s: s.q, states, jnp.asarray(rng.uniform(-qmax, qmax, (B, nj)), system.dtype))
    states = eqx.tree_at(lambda s: s.vel, states, jnp.asarray(rng.normal(0, vel_scale, (B, 6)), system.dtype))
    kin = jax.vmap(lambda s: forward_kinematics(system, s))(states)
    anchors = jax.vmap(lambda k: point_positions(system, k))(kin)
    return eqx.tree_at(lambda s: s.anchor, states, anchors)


def _assert_states_close(ref, got, rtol):
    for name in FIELDS:
        a, b = np.asarray(getattr(ref, name)), np.asarray(getattr(got, name))
        scale = max(1.0, float(np.max(np.abs(a))))
        np.testing.assert_allclose(b, a, rtol=rtol, atol=rtol * scale, err_msg=name)


def test_roundtrip_layout():
    system = sj.make_system(dtype=F64)
    states = _batch(system, 3, 0)
    s = soa.to_soa(states)
    assert s.pos.shape == (3, 3) and s.anchor.shape == (3, 10, 8, 3) and s.q.shape == (9, 3)
    back = soa.from_soa(s)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(back, name), getattr(states, name))


def test_step_matches_reference_f64():
    system = sj.make_system(sj.WormSpec(n_segments=3, n_muscles=2), terrain=Plane(0.15), dtype=F64)
    states = _batch(system, 4, 1, clearance=-0.01)
    tau = jnp.asarray(np.random.default_rng(2).normal(0, 20, (4, 2)))
    ref, dref = jax.vmap(lambda s, t: sj.physics.integrator.step_with_depth(system, s, t, 2e-3))(states, tau)
    new, d = jax.jit(lambda s, t: soa.step_with_depth(system, s, t, 2e-3))(soa.to_soa(states), tau.T)
    _assert_states_close(ref, soa.from_soa(new), 1e-12)
    np.testing.assert_allclose(d, dref, rtol=1e-12, atol=1e-15)
    assert float(np.max(dref)) > 0  # in contact


@pytest.mark.parametrize("fast_math", [False, True])
def test_rollout_200_steps_matches_reference_f64(fast_math):
    """200 steps on a slope with contact, sticking anchors and joint limits engaged, compiled
    plain and with :data:`snakejax.physics.soa.FAST_MATH_OPTIONS` (what ``evaluate`` runs)."""
    system = sj.make_system(terrain=Plane(0.2), dtype=F64)
    B, n = 3, 200
    states = _batch(system, B, 3, clearance=0.01, qmax=1.45)
    t = np.arange(n) * 2e-3
    amp = np.array([15.0, 30.0, 40.0])
    phase = np.arange(9) * 0.7
    torques = amp[:, None, None] * np.sin(2 * np.pi * t[None, :, None] / 0.5 - phase[None, None, :])
    torques = jnp.asarray(torques)  # (B, n, nj)
    ref = jax.jit(jax.vmap(lambda s, tq: sj.simulate(system, s, tq, 2e-3, n, stride=1)))(states, torques)
    got = soa.jit(lambda s, tq: soa.simulate_soa(system, s, tq, 2e-3, n, stride=1), fast_math=fast_math)(
        soa.to_soa(states), jnp.transpose(torques, (1, 2, 0))
    )
    _assert_states_close(ref.final, soa.from_soa(got.final), 1e-9)
    np.testing.assert_allclose(got.max_depth, ref.max_depth, rtol=1e-9)
    np.testing.assert_array_equal(got.blew_up, ref.blew_up)
    assert not np.any(ref.blew_up)
    # The scenario exercised what it should.
    q = np.asarray(ref.states.q)
    assert np.any(np.abs(q) > system.spec.joint_limit), "joint limits not reached"
    assert float(np.min(ref.max_depth)) > 0, "no contact"
    kin = jax.vmap(jax.vmap(lambda s: forward_kinematics(system, s)))(ref.states)
    pts = jax.vmap(jax.vmap(lambda k: point_positions(system, k)))(kin)
    stuck = np.linalg.norm(np.asarray(ref.states.anchor - pts), axis=-1) > 1e-6
    assert stuck.any(), "no friction anchor engaged"
    # Recorded trajectory agrees at every step too.
    rec = soa.from_soa(got.states)  # (n, B, ...)
    np.testing.assert_allclose(rec.q, np.swapaxes(ref.states.q, 0, 1), rtol=1e-9, atol=1e-9)
    first = jax.tree_util.tree_map(lambda x: x[:, 0], ref.states)
    _assert_states_close(first, jax.tree_util.tree_map(lambda x: x[0], rec), 1e-12)  # one step


@pytest.mark.parametrize("fast_math", [False, True])
def test_general_axes_velocity_friction_and_blowup_match_reference(fast_math):
    """Non-default joint axes, hinge height and the velocity friction model (generic code
    path); with fast math, NaN/inf semantics are kept, so the blow-up is still caught."""
    spec = sj.WormSpec(n_segments=4, n_muscles=2, joint_axes=((0, 1, 0), (0, 0.6, 0.8), (1, 1, 0)), hinge_height=0.2)
    system = sj.make_system(spec, contact=sj.ContactParams(friction_model="velocity"), terrain=Plane(-0.1), dtype=F64)
    states = _batch(system, 3, 4, clearance=0.0)
    tau = jnp.asarray(np.random.default_rng(5).normal(0, 10, (3, 60, 3)))
    tau = tau.at[2].multiply(1e4)  # candidate 2 blows up
    ref = jax.vmap(lambda s, tq: sj.simulate(system, s, tq, 2e-3, 60))(states, tau)
    got = soa.jit(lambda s, tq: soa.simulate_soa(system, s, tq, 2e-3, 60), fast_math=fast_math)(
        soa.to_soa(states), jnp.transpose(tau, (1, 2, 0))
    )
    np.testing.assert_array_equal(got.blew_up, ref.blew_up)
    assert list(np.asarray(got.blew_up)) == [False, False, True]
    np.testing.assert_allclose(got.blowup_time, ref.blowup_time, rtol=1e-12)
    _assert_states_close(ref.final, soa.from_soa(got.final), 1e-9)


def test_batch_position_independence_float32():
    """One candidate in lanes 0, 5, 9, 13 of a batch of 16 and in a batch of 32: bit-identical."""
    system = sj.make_system(sj.WormSpec(n_segments=5, n_muscles=2), dtype=jnp.float32)
    n, nj = 40, 4
    others = soa.to_soa(_batch(system, 32, 6, clearance=0.0))
    target = soa.to_soa(_batch(system, 1, 7, clearance=0.0))
    rng = np.random.default_rng(8)
    tq_others = jnp.asarray(rng.normal(0, 20, (n, nj, 32)), jnp.float32)
    tq_target = jnp.asarray(rng.normal(0, 20, (n, nj, 1)), jnp.float32)
    run = jax.jit(lambda s, tq: soa.simulate_soa(system, s, tq, 2e-3, n).final)

    def place(B, lane):
        s = jax.tree_util.tree_map(lambda o, t: o[..., :B].at[..., lane].set(t[..., 0]), others, target)
        return s, tq_others[..., :B].at[..., lane].set(tq_target[..., 0])

    results = []
    for B, lane in ((16, 0), (16, 5), (16, 9), (16, 13), (32, 0), (32, 21)):
        out = run(*place(B, lane))
        results.append({k: np.asarray(getattr(out, k))[..., lane] for k in FIELDS})
    for r in results[1:]:
        for k in FIELDS:
            np.testing.assert_array_equal(r[k], results[0][k], err_msg=k)
    assert np.all(np.isfinite(results[0]["pos"]))


def test_gradient_matches_finite_differences_f64():
    spec = sj.WormSpec(n_segments=3, n_muscles=2)
    system = sj.make_system(spec, terrain=Plane(0.1), dtype=F64)
    s = soa.to_soa(_batch(system, 2, 9, clearance=0.0, qmax=0.5))
    t = jnp.arange(50) * 2e-3
    shape = jnp.stack([jnp.sin(2 * jnp.pi * t / 0.4 + k) for k in range(2)], axis=1)  # (50, nj)

    def loss(a):
        tq = a * shape[:, :, None] * jnp.array([1.0, 0.7])
        out = soa.simulate_soa(system, s, tq, 2e-3, 50, stride=25, remat=True).final
        return jnp.sum(out.pos[0] + 0.3 * out.pos[2]) + jnp.sum(out.q**2)

    a0 = 12.0
    g = jax.jit(jax.grad(loss))(a0)
    h = 1e-4
    fd = (loss(a0 + h) - loss(a0 - h)) / (2 * h)
    assert np.isfinite(g) and abs(float(g)) > 1e-6
    np.testing.assert_allclose(float(g), float(fd), rtol=1e-5)


def test_rollout_soa_matches_objective_rollout():
    spec = sj.WormSpec(n_segments=4, n_muscles=3)
    system = sj.make_system(spec, terrain=Plane(0.05), dtype=F64)
    layout = ControllerLayout(n_muscles=3)
    rng = np.random.default_rng(10)
    thetas = np.stack([lee2009(), *[np.concatenate([rng.uniform(0, 1, 27), [rng.uniform(0.3, 1.2)]]) for _ in range(2)]])
    thetas = jnp.asarray(thetas)
    dt = 2e-3
    # Phase lengths that are not multiples of dt: at exact multiples the switch test
    # ``elapsed >= march_time`` is a tie decided by the last bit of the accumulated time,
    # which XLA:CPU rounds differently in different programs (the reference's own time is
    # 0.02 or 0.020000000000000004 after ten 2 ms steps depending on the batch shape).
    gaits = (
        GaitConfig(march_time=0.301, max_pause=0.201),
        GaitConfig(march_time=0.301, max_pause=0.201, pause="pd", switching="smooth"),
    )
    for gait in gaits:
        cfg = ObjectiveConfig(gait=gait, n_cycles=2)
        n = sj.horizon_steps(cfg, dt)
        ref = jax.vmap(lambda th, n=n, cfg=cfg: rollout(system, th, dt, n, layout=layout, config=cfg))(thetas)
        got = soa.rollout_soa(system, thetas, dt, n, layout=layout, config=cfg)
        for name in ("score", "surrogate", "speed", "distance", "time", "max_roll"):
            np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=1e-9, atol=1e-12, err_msg=name)
        for name in ("fell", "blew_up", "completed"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
        assert np.all(np.asarray(got.completed))


def test_errors_at_the_boundary():
    system = sj.make_system(dtype=F64)
    s = soa.to_soa(_batch(system, 2, 0))
    with pytest.raises(ValueError, match=r"tau must have shape \(n_joints, B\) = \(9, 2\)"):
        soa.step(system, s, jnp.zeros((2, 9)), 2e-3)
    with pytest.raises(ValueError, match=r"SoAState.q must have shape \(9, 2\)"):
        soa.step(system, eqx.tree_at(lambda x: x.q, s, jnp.zeros((2, 9))), jnp.zeros((9, 2)), 2e-3)
    with pytest.raises(ValueError, match=r"torque array must have shape \(n_steps, n_joints, B\) = \(5, 9, 2\)"):
        soa.simulate_soa(system, s, jnp.zeros((5, 2, 9)), 2e-3, 5)
    with pytest.raises(ValueError, match="dt must be positive"):
        soa.simulate_soa(system, s, jnp.zeros((5, 9, 2)), -1.0, 5)
    with pytest.raises(ValueError, match="n_steps"):
        soa.simulate_soa(system, s, jnp.zeros((5, 9, 2)), 2e-3, 0)
    with pytest.raises(NotImplementedError, match="semi_implicit"):
        soa.step(system, s, jnp.zeros((9, 2)), 2e-3, method="rk4")
    with pytest.raises(TypeError, match="SoAState"):
        soa.step(system, soa.from_soa(s), jnp.zeros((9, 2)), 2e-3)
    with pytest.raises(ValueError, match=r"thetas must have shape \(B, 28\)"):
        soa.rollout_soa(system, jnp.zeros(28), 2e-3, 10)
    with pytest.raises(ValueError, match="to_soa expects"):
        soa.to_soa(eqx.tree_at(lambda x: x.time, soa.from_soa(s), jnp.zeros((2, 1))))
    assert math.isfinite(float(system.blowup_speed))
