"""Analytic and invariant checks of the simulator core (issue 2, tests 1, 2, 4, 5, 6)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj

F64 = jnp.float64
ZERO9 = staticmethod(lambda t: jnp.zeros(9))


def _zeros(nj):
    return lambda t: jnp.zeros(nj)


def _state_at(traj, k):
    return jax.tree_util.tree_map(lambda x: x[k], traj.states)


def test_free_fall_matches_parabola_to_first_order():
    """Semi-implicit Euler: z_n = z0 − g dt² n(n+1)/2, i.e. error g·t·dt/2, first order in dt."""
    system = sj.make_system(dtype=F64)
    s0 = sj.initial_state(system, clearance=50.0)
    g, T = 9.81, 1.0
    errs = []
    for dt in (2e-3, 1e-3):
        n = int(round(T / dt))
        traj = sj.simulate(system, s0, _zeros(9), dt, n, stride=n)
        z = float(traj.final.pos[2])
        exact = float(s0.pos[2]) - 0.5 * g * T**2
        errs.append(abs(z - exact))
        assert errs[-1] == pytest.approx(0.5 * g * T * dt, rel=1e-6)
        # The body falls rigidly: no rotation, no joint motion, no drift.
        np.testing.assert_allclose(traj.final.q, 0.0, atol=1e-12)
        np.testing.assert_allclose(traj.final.pos[:2], s0.pos[:2], atol=1e-12)
    assert errs[0] / errs[1] == pytest.approx(2.0, rel=1e-3)
    # RK4 integrates the parabola exactly.
    traj = sj.simulate(system, s0, _zeros(9), 1e-2, 100, stride=100, method="rk4")
    assert float(traj.final.pos[2]) == pytest.approx(float(s0.pos[2]) - 0.5 * g, abs=1e-9)


@pytest.fixture(scope="module")
def free_chain():
    spec = sj.WormSpec(joint_damping=0.0)
    system = sj.make_system(spec=spec, gravity=0.0, dtype=F64)
    rng = np.random.default_rng(0)
    s0 = sj.initial_state(system, clearance=100.0, qd=rng.normal(size=9), vel=0.3 * rng.normal(size=6))
    return system, s0


def test_momentum_conserved_without_gravity_or_contact(free_chain):
    """Exact dynamics conserve world linear and angular momentum (RK4 at dt = 1 ms, 2 s)."""
    system, s0 = free_chain
    traj = sj.simulate(system, s0, _zeros(9), 1e-3, 2000, stride=100, method="rk4")
    L0, H0 = sj.momentum(system, s0)
    for k in range(traj.states.time.shape[0]):
        L, H = sj.momentum(system, _state_at(traj, k))
        assert float(jnp.linalg.norm(L - L0) / jnp.linalg.norm(L0)) < 1e-6
        assert float(jnp.linalg.norm(H - H0) / jnp.linalg.norm(H0)) < 1e-6
    assert np.abs(np.asarray(traj.states.qd)).max() > 0.5  # the joints really moved


def test_energy_drift_over_ten_seconds(free_chain):
    """RK4 at the default dt keeps energy to < 1e-3 over 10 s; semi-implicit Euler's energy
    error is first order in dt (halving dt halves it)."""
    system, s0 = free_chain
    dt = sj.DEFAULT_DT
    n = int(round(10.0 / dt))
    E0 = float(sj.total_energy(system, s0))
    traj = sj.simulate(system, s0, _zeros(9), dt, n, stride=n // 20, method="rk4")
    drift = max(abs(float(sj.total_energy(system, _state_at(traj, k))) - E0) / E0 for k in range(20))
    assert drift < 1e-3
    errs = []
    for h in (dt, dt / 2):
        m = int(round(2.0 / h))
        tr = sj.simulate(system, s0, _zeros(9), h, m, stride=m)
        errs.append(abs(float(sj.total_energy(system, tr.final)) - E0) / E0)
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


@pytest.mark.parametrize("slope", [0.5, 1.2])
def test_incline_stick_and_slide(slope):
    """Below atan(μ) the passive worm stays put (creep < 1e-2 over 5 s); above, it slides with
    acceleration g(sin θ − μ cos θ) within 5%."""
    mu = 1.0
    system = sj.make_system(terrain=sj.Plane(slope), contact=sj.ContactParams(friction=mu), dtype=F64)
    s0 = sj.initial_state(system)
    dt = sj.DEFAULT_DT
    n = int(round(5.0 / dt))
    traj = sj.simulate(system, s0, _zeros(9), dt, n, stride=n // 50)
    assert not bool(traj.blew_up)
    th = np.arctan(slope)
    uphill = np.array([np.cos(th), 0.0, np.sin(th)])
    disp = np.asarray(traj.states.pos - s0.pos) @ uphill
    t = np.asarray(traj.states.time)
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
