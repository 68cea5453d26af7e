"""Analytic and invariant checks of the simulator core (issue 2, tests 1, 2, 4, 5, 6).

A single worm is batch shape ``()``: state leaves ``(3,)``, ``(nj,)``…; recorded
``Trajectory.states`` leaves ``(T, 3)``, ``(T, nj)``….  Runs that differ only in dt are one
batch with a per-candidate dt (one compiled program); the candidate axis is last.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax.model.state import frames, stack_states

F64 = jnp.float64


def _zeros(nj):
    return lambda t: jnp.zeros(nj)


def _state_at(traj, k, lane=None):
    """Record ``k`` of a trajectory (of candidate ``lane`` of a batch (B,))."""
    if lane is None:
        return jax.tree_util.tree_map(lambda x: x[k], traj.states)
    return jax.tree_util.tree_map(lambda x: x[k, ..., lane], traj.states)


def _rk4_compiled(fn, *args):
    """``jit(fn)`` compiled without XLA's backend optimisation: the RK4 graph (four kinematics
    and articulated-body passes a step) then compiles markedly faster and runs about as fast."""
    return jax.jit(fn).lower(*args).compile(compiler_options={"xla_backend_optimization_level": 0})(*args)


def test_free_fall_matches_parabola_to_first_order():
    """Semi-implicit Euler: z_n = z0 − g dt² n(n+1)/2, i.e. error g·t·dt/2, first order in dt."""
    system = sj.make_system(dtype=F64)
    s0 = sj.initial_state(system, clearance=50.0)
    g, T = 9.81, 1.0
    dts = np.array([2e-3, 1e-3])
    # One batch, one dt per candidate: after 500 steps candidate 0 is at t = 1 s, after 1000 candidate 1.
    traj = sj.simulate(system, sj.broadcast_state(s0, (2,)), _zeros(9), dts, 1000, stride=500)
    assert traj.states.pos.shape == (2, 3, 2) and traj.states.q.shape == (2, 9, 2)
    errs = []
    for lane, (k, t) in enumerate(((0, T), (1, T))):
        st = _state_at(traj, k, lane)
        assert float(st.time) == pytest.approx(t, abs=1e-12)
        z = float(st.pos[2])
        exact = float(s0.pos[2]) - 0.5 * g * T**2
        errs.append(abs(z - exact))
        assert errs[-1] == pytest.approx(0.5 * g * T * dts[lane], rel=1e-6)
        # The body falls rigidly: no rotation, no joint motion, no drift.
        np.testing.assert_allclose(st.q, 0.0, atol=1e-12)
        np.testing.assert_allclose(st.pos[:2], s0.pos[:2], atol=1e-12)
        np.testing.assert_allclose(st.quat, s0.quat, atol=1e-12)
    assert errs[0] / errs[1] == pytest.approx(2.0, rel=1e-3)
    # Candidate 0 after 1000 steps (t = 2 s): still the discrete parabola.
    z2 = float(traj.final.pos[2, 0])
    assert abs(z2 - (float(s0.pos[2]) - 0.5 * g * 4.0)) == pytest.approx(0.5 * g * 2.0 * 2e-3, rel=1e-6)
    # RK4 integrates the parabola exactly (a 2-segment worm: the integrator does not care, and
    # its RK4 graph compiles in a fraction of the 10-segment one's time).
    pair = sj.make_system(sj.WormSpec(n_segments=2, n_muscles=1), dtype=F64)
    p0 = sj.initial_state(pair, clearance=50.0)
    traj = _rk4_compiled(lambda s: sj.simulate(pair, s, _zeros(1), 1e-2, 100, stride=100, method="rk4"), p0)
    assert float(traj.final.pos[2]) == pytest.approx(float(p0.pos[2]) - 0.5 * g, abs=1e-9)


@pytest.fixture(scope="module")
def free_chain():
    spec = sj.WormSpec(joint_damping=0.0)
    system = sj.make_system(spec=spec, gravity=0.0, dtype=F64)
    rng = np.random.default_rng(0)
    s0 = sj.initial_state(system, clearance=100.0, qd=rng.normal(size=9), vel=0.3 * rng.normal(size=6))
    return system, s0


@pytest.fixture(scope="module")
def free_chain_rk4(free_chain):
    """RK4 from the free chain's state, candidate 0 at dt = 1 ms (5 s), candidate 1 at
    2 ms (10 s), 5000 steps recorded every 250."""
    system, s0 = free_chain
    dts = jnp.array([1e-3, 2e-3])
    return _rk4_compiled(
        lambda s, dt: sj.simulate(system, s, _zeros(9), dt, 5000, stride=250, method="rk4"),
        sj.broadcast_state(s0, (2,)),
        dts,
    )


def test_momentum_conserved_without_gravity_or_contact(free_chain, free_chain_rk4):
    """Exact dynamics conserve world linear and angular momentum (RK4 at dt = 1 ms, 5 s)."""
    system, s0 = free_chain
    traj = free_chain_rk4
    L0, H0 = sj.momentum(system, s0)
    assert L0.shape == H0.shape == (3,)
    assert traj.states.time.shape == (20, 2)
    np.testing.assert_allclose(traj.states.time[:, 0], 0.25 * np.arange(1, 21), rtol=1e-12)
    # Every record of candidate 0 at once: a State whose batch axis is time, (20,).
    rec = frames(jax.tree_util.tree_map(lambda x: x[..., 0], traj.states))
    L, H = sj.momentum(system, rec)
    assert L.shape == H.shape == (3, 20)
    for got, ref in ((L, L0), (H, H0)):
        err = np.linalg.norm(np.asarray(got) - np.asarray(ref)[:, None], axis=0) / float(jnp.linalg.norm(ref))
        assert np.all(err < 1e-6)
    # One record against the single-state call.
    L5, H5 = sj.momentum(system, _state_at(traj, 5, 0))
    np.testing.assert_allclose(L5, L[:, 5], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(H5, H[:, 5], rtol=1e-12, atol=1e-14)
    assert np.abs(np.asarray(traj.states.qd[:, :, 0])).max() > 0.5  # the joints really moved


def test_energy_drift_over_ten_seconds(free_chain, free_chain_rk4):
    """RK4 at 2 ms keeps energy to < 1e-3 over 10 s; semi-implicit Euler's energy error is
    first order in dt (halving dt halves it), < 2 % at 2 ms over 2 s."""
    system, s0 = free_chain
    dt = 2e-3
    E0 = float(sj.total_energy(system, s0))
    traj = free_chain_rk4
    assert float(traj.final.time[1]) == pytest.approx(10.0, abs=1e-9)
    E = sj.total_energy(system, frames(traj.states))  # batch (2, 20): candidates, records
    assert E.shape == (2, 20)
    drift = float(np.max(np.abs(np.asarray(E[1]) - E0))) / E0
    assert drift < 1e-3
    assert float(np.max(np.abs(np.asarray(E[0]) - E0))) / E0 < drift  # smaller at the smaller dt
    # Semi-implicit Euler at dt and dt/2 over 2 s: one batch; record 0 of candidate 0 (1000
    # steps of dt) and record 1 of candidate 1 (2000 steps of dt/2) are both at t = 2 s.
    tr = sj.simulate(system, sj.broadcast_state(s0, (2,)), _zeros(9), np.array([dt, dt / 2]), 2000, stride=1000)
    ends = [_state_at(tr, 0, 0), _state_at(tr, 1, 1)]
    both = stack_states(ends)
    np.testing.assert_allclose(both.time, 2.0, atol=1e-9)
    errs = list(np.abs(np.asarray(sj.total_energy(system, both)) - E0) / E0)
    assert errs[0] < 2e-2
    assert 1.5 < errs[0] / errs[1] < 2.7


def test_rest_on_flat_ground():
    """Released just above the ground, the straight worm settles: penetration < 1% of the side,
    horizontal drift < 1e-3 over 10 s."""
    system = sj.make_system(dtype=F64)
    s0 = sj.initial_state(system, clearance=0.01)
    dt = sj.DEFAULT_DT
    n = int(round(10.0 / dt))
    traj = sj.simulate(system, s0, _zeros(9), dt, n, stride=n // 10)
    assert not bool(traj.blew_up)
    assert float(traj.max_depth) < 0.01 * system.spec.side
    drift = np.linalg.norm(np.asarray(traj.states.pos[:, :2] - s0.pos[:2]), axis=1).max()
    assert drift < 1e-3
    # It comes to rest lying flat.
    assert float(jnp.abs(traj.final.vel).max()) < 1e-3
    assert float(traj.final.pos[2]) == pytest.approx(0.5, abs=0.005)


def test_incline_stick_and_slide():
    """Below atan(μ) the passive worm stays put (creep < 1e-2 over 5 s); above, it slides with
    acceleration g(sin θ − μ cos θ) within 5%.  Both slopes are one batch, a plane per
    candidate (one compiled program)."""
    import equinox as eqx

    mu, slopes = 1.0, np.array([0.5, 1.2])
    planes = eqx.tree_at(lambda t: t.slope, sj.Plane(0.0), jnp.asarray(slopes))
    system = sj.make_system(terrain=planes, contact=sj.ContactParams(friction=mu), dtype=F64)
    s0 = sj.initial_state(system)
    assert s0.batch_shape == (2,)
    dt = sj.DEFAULT_DT
    n = int(round(5.0 / dt))
    traj = sj.simulate(system, s0, lambda t: jnp.zeros((9, 2)), dt, n, stride=n // 50)
    assert not np.asarray(traj.blew_up).any()
    t = np.asarray(traj.states.time)[:, 0]
    for lane, slope in enumerate(slopes):
        th = np.arctan(slope)
        uphill = np.array([np.cos(th), 0.0, np.sin(th)])
        disp = (np.asarray(traj.states.pos)[..., lane] - np.asarray(s0.pos)[..., lane]) @ uphill
        if np.tan(th) < mu:
            assert np.abs(disp).max() < 1e-2
        else:
            expected = 9.81 * (np.sin(th) - mu * np.cos(th))
            late = t > 1.0
            acc = 2 * np.polyfit(t[late], disp[late], 2)[0]
            assert acc == pytest.approx(-expected, rel=0.05)


def test_planar_symmetry():
    """Pitch-only torques on flat ground keep lateral position, roll and yaw at zero."""
    system = sj.make_system(dtype=F64)
    s0 = sj.initial_state(system)
    phase = jnp.arange(9) * 0.8

    def wave(t):
        return 20.0 * jnp.sin(2 * jnp.pi * t / 0.7 - phase)

    traj = sj.simulate(system, s0, wave, 2e-3, 1000, stride=10)
    assert not bool(traj.blew_up)
    assert np.abs(np.asarray(traj.states.pos[:, 1])).max() < 1e-9
    # A pure pitch quaternion has x = z = 0.
    assert np.abs(np.asarray(traj.states.quat[:, [1, 3]])).max() < 1e-9
    assert np.abs(np.asarray(traj.states.vel[:, [0, 2, 4]])).max() < 1e-9
    # ... while the body really moved in the sagittal plane.
    assert np.abs(np.asarray(traj.states.q)).max() > 0.1
