"""March/pause gait: pause controllers, switching logic, and straightening a bent worm."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax.control.controller import ControllerLayout, lee2009
from snakejax.control.gait import (
    GaitCarry,
    GaitConfig,
    MarchPause,
    constant_pause_torque,
    pause_torque,
    pd_pause_torque,
    settled,
)
from snakejax.task.objective import ObjectiveConfig, horizon_steps, rollout

F32 = jnp.float32
DT = 2e-3


def test_pause_torques_respect_the_limit():
    q = jnp.array([-1.0, -0.04, 0.0, 0.03, 0.2, 1.5])
    qd = jnp.array([3.0, 0.0, -1.0, 0.0, 0.0, -20.0])
    np.testing.assert_array_equal(constant_pause_torque(q, 40.0, 0.05), [40.0, 0.0, 0.0, 0.0, -40.0, -40.0])
    smooth = constant_pause_torque(q, 40.0, 0.05, smooth=True)
    assert np.all(np.abs(smooth) <= 40.0) and np.all(np.sign(smooth) == -np.sign(q))
    pd = pd_pause_torque(q, qd, 40.0, 100.0, 20.0)
    assert np.all(np.abs(pd) <= 40.0)
    np.testing.assert_allclose(pd_pause_torque(q * 1e-4, 0 * qd, 40.0, 100.0, 20.0), -100.0 * q * 1e-4, rtol=1e-6)
    assert bool(settled(jnp.full(9, 0.01), jnp.full(9, 0.1), 0.05, 0.2))
    assert not bool(settled(jnp.full(9, 0.01).at[4].set(0.06), jnp.full(9, 0.1), 0.05, 0.2))
    assert not bool(settled(jnp.full(9, 0.01), jnp.full(9, 0.1).at[0].set(-0.3), 0.05, 0.2))
    cfg = GaitConfig()
    np.testing.assert_array_equal(
        pause_torque(cfg, q, qd), constant_pause_torque(q, cfg.pause_torque, cfg.straight_tol)
    )
    cfg = GaitConfig(pause="pd")
    np.testing.assert_array_equal(pause_torque(cfg, q, qd), pd_pause_torque(q, qd, cfg.pause_torque, cfg.kp, cfg.kd))


def test_gait_config_validation():
    for kwargs, word in [
        (dict(pause="stop"), "pause"),
        (dict(switching="soft"), "switching"),
        (dict(march_time=0.0), "march_time"),
        (dict(max_pause=float("inf")), "max_pause"),
        (dict(kd=-1.0), "kd"),
        (dict(switching="smooth", blend_time=2.0), "blend_time"),
    ]:
        with pytest.raises(ValueError, match=word):
            GaitConfig(**kwargs)
    assert GaitConfig().cycle_max == 5.0
    assert GaitConfig().pause == "constant" and GaitConfig().switching == "hard"


def _policy(cfg, system):
    ctrl = ControllerLayout().unflatten(jnp.asarray(lee2009(), system.dtype))
    return MarchPause(controller=ctrl, muscle_map=system.muscle_map, config=cfg)


def test_hard_switching_logic_without_physics():
    system = sj.make_system(dtype=F32)
    cfg = GaitConfig(march_time=1.0, max_pause=0.5)
    pol = _policy(cfg, system)
    s = sj.initial_state(system)
    bent = eqx.tree_at(lambda x: x.q, s, jnp.full(9, 0.3, F32))
    k_s, k_bent = sj.forward_kinematics(system, s), sj.forward_kinematics(system, bent)
    c = pol.init(s)
    assert c.marching.shape == c.phase_start.shape == c.cycles.shape == ()
    tau, c1 = pol(jnp.float32(0.5), bent, k_bent, c)  # marching: the controller's torque, restarted at t = 0
    assert tau.shape == (9,)
    np.testing.assert_allclose(tau, pol.controller.joint_torques(system.muscle_map, 0.5), rtol=1e-6)
    assert bool(c1.marching) and int(c1.cycles) == 0
    tau, c2 = pol(jnp.float32(1.0), bent, k_bent, c1)  # march over -> pause torque, clock restarts
    np.testing.assert_allclose(tau, pause_torque(cfg, bent.q, bent.qd))
    assert not bool(c2.marching) and float(c2.phase_start) == 1.0
    _, c3 = pol(jnp.float32(1.2), bent, k_bent, c2)  # still bent: pause goes on
    assert not bool(c3.marching) and int(c3.cycles) == 0
    tau, c4 = pol(jnp.float32(1.3), s, k_s, c3)  # straight and still: pause ends, next march starts at phase 0
    assert bool(c4.marching) and int(c4.cycles) == 1 and float(c4.phase_start) == pytest.approx(1.3)
    np.testing.assert_allclose(tau, pol.controller.joint_torques(system.muscle_map, 0.0), rtol=1e-6)
    _, c5 = pol(jnp.float32(1.5), bent, k_bent, c2)  # bent but max_pause reached: pause ends anyway
    assert bool(c5.marching) and int(c5.cycles) == 1


def test_hard_switching_per_candidate_in_a_batch():
    """The same switches for a batch (B,) of worms, each candidate on its own clock and state:
    the gait's carry and torques are (*batch) / (nj, *batch), candidate last."""
    system = sj.make_system(dtype=F32)
    cfg = GaitConfig(march_time=1.0, max_pause=0.5)
    layout = ControllerLayout()
    theta = jnp.asarray(lee2009(), F32)
    ctrl = layout.unflatten(jnp.stack([theta, theta, theta, theta]))  # (B, P) -> batch (4,)
    pol = MarchPause(controller=ctrl, muscle_map=system.muscle_map, config=cfg)
    one = _policy(cfg, system)
    s = sj.initial_state(system, batch_shape=(4,))
    q = jnp.asarray(np.array([[0.3], [0.3], [0.0], [0.3]]).T * np.ones((9, 1)), F32)  # candidate 2 straight
    state = eqx.tree_at(lambda x: x.q, s, q)
    kin = sj.forward_kinematics(system, state)
    c = GaitCarry(
        marching=jnp.array([True, False, False, False]),
        phase_start=jnp.array([0.0, 1.0, 1.0, 1.0], F32),
        cycles=jnp.zeros(4, jnp.int32),
    )
    t = jnp.array([1.0, 1.2, 1.3, 1.5], F32)  # march over; still bent; straight: settled; max_pause reached
    tau, new = pol(t, state, kin, c)
    assert tau.shape == (9, 4) and new.cycles.shape == (4,)
    np.testing.assert_array_equal(new.marching, [False, False, True, True])
    np.testing.assert_array_equal(new.cycles, [0, 0, 1, 1])
    np.testing.assert_allclose(new.phase_start, [1.0, 1.0, 1.3, 1.5], rtol=1e-7)
    for i in range(4):
        lane = state.lane(i)
        ci = jax.tree_util.tree_map(lambda x, i=i: x[i], c)
        tau_i, new_i = one(t[i], lane, sj.forward_kinematics(system, lane), ci)
        np.testing.assert_allclose(tau[:, i], tau_i, rtol=1e-6, atol=1e-6)
        assert bool(new_i.marching) == bool(new.marching[i]) and int(new_i.cycles) == int(new.cycles[i])


def test_smooth_switching_is_continuous_in_time():
    system = sj.make_system(dtype=F32)
    cfg = GaitConfig(march_time=1.0, max_pause=0.5, switching="smooth", blend_time=0.1)
    pol = _policy(cfg, system)
    s = eqx.tree_at(lambda x: x.q, sj.initial_state(system), jnp.full(9, 0.3, F32))
    kin = sj.forward_kinematics(system, s)
    c = pol.init(s)
    ts = jnp.arange(0.0, 3.0, 1e-3, dtype=F32)
    taus, carries = jax.vmap(lambda t: pol(t, s, kin, c))(ts)
    assert taus.shape == (3000, 9)
    assert float(jnp.max(jnp.abs(jnp.diff(taus, axis=0)))) < 2.0  # no jumps (hard switching jumps by ~50)
    np.testing.assert_allclose(taus[1200], pause_torque(cfg, s.q, s.qd), rtol=1e-6)  # mid-pause
    np.testing.assert_array_equal(np.asarray(carries.cycles)[[0, 1499, 1500, 2999]], [0, 0, 1, 1])


class StartPaused(MarchPause):
    """The gait started in its pause phase (so the test sees exactly one pause)."""

    def init(self, state):
        return GaitCarry(marching=jnp.array(False), phase_start=state.time, cycles=jnp.zeros((), jnp.int32))


@pytest.mark.parametrize("pause", ["pd", "constant"])
def test_pause_straightens_a_bent_worm_within_its_time_limit(pause):
    """A worm curled up by 0.15 rad at every joint (tail in the air) is made straight and still
    before max_pause: the pause ends on the settled test, not on the timer."""
    system = sj.make_system(dtype=F32)
    cfg = GaitConfig(march_time=5.0, max_pause=2.5, pause=pause)
    zero = ControllerLayout().unflatten(jnp.asarray(np.append(np.full(27, 0.5), 0.7), F32))  # zero torque
    pol = StartPaused(controller=zero, muscle_map=system.muscle_map, config=cfg)
    bent = sj.initial_state(system, q=jnp.full(9, -0.15, F32))
    n = int(round((cfg.max_pause + 0.3) / DT))
    traj = jax.jit(lambda s: sj.simulate(system, s, pol, DT, n, stride=n))(bent)
    final, carry = traj.final, traj.carry
    assert not bool(traj.blew_up)
    assert int(carry.cycles) == 1  # the pause ended ...
    pause_end = float(carry.phase_start)
    assert bool(carry.marching) and pause_end < cfg.max_pause - 0.1  # ... because the body was straight and still
    # After it the zero-torque march leaves the worm lying straight.
    assert float(jnp.max(jnp.abs(final.q))) < 2 * cfg.straight_tol


def test_surrogate_gradient_with_smooth_switching():
    """The smooth surrogate is differentiable through the rollout (w.r.t. unconstrained params).

    On a 4-segment worm with the default three muscles: reverse mode through the unrolled
    engine compiles slowly for the full worm, and the code path is the same."""
    system = sj.make_system(sj.WormSpec(n_segments=4, n_muscles=3), dtype=F32)
    cfg = ObjectiveConfig(
        gait=GaitConfig(march_time=0.2, max_pause=0.1, pause="pd", switching="smooth", blend_time=0.05), n_cycles=1
    )
    layout = ControllerLayout()
    n = horizon_steps(cfg, DT)

    def f(z):
        return rollout(system, layout.from_unconstrained(z), DT, n, layout=layout, config=cfg).surrogate

    z = layout.to_unconstrained(jnp.asarray(lee2009(), F32))
    vg = jax.jit(jax.value_and_grad(f))  # one program for the gradient and the differences below
    value, grad = vg(z)
    assert np.isfinite(float(value)) and np.all(np.isfinite(grad))
    assert float(jnp.linalg.norm(grad)) > 1e-3
    # The period's gradient matches a central difference.  (The small worm's surrogate is rough
    # on the 1e-3 scale of the unconstrained period, contact events; at ±1e-4 the float64
    # difference equals the gradient to 1e-8, and float32 to about 2 %.)
    h = 1e-4
    e = jnp.zeros_like(z).at[-1].set(h)
    fd = (vg(z + e)[0] - vg(z - e)[0]) / (2 * h)
    np.testing.assert_allclose(grad[-1], fd, rtol=0.1)
