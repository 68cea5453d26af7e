"""The batch-last engine against the golden float64 oracle, lane independence, gradients, boundaries.

The oracle is ``tests/data/golden.npz`` (see ``tests/data/README.md``): trajectories and
objective outcomes recorded in float64 from the reference engine (``snakejax.simulate`` under
``vmap``) that this engine replaced.  It is stored batch first (``pos (B, 3)``,
``anchor (B, nb, P, 3)``, recorded leaves ``(B, T, ...)``); :func:`golden_state` converts it
to the batch-last :class:`~snakejax.State`.
"""

import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax.control.controller import ControllerLayout
from snakejax.control.gait import GaitConfig
from snakejax.model.state import frames, stack_states
from snakejax.physics import algebra as al
from snakejax.physics.kinematics import point_positions
from snakejax.physics.params import Params
from snakejax.task.objective import ObjectiveConfig

F64 = jnp.float64
FIELDS = ("pos", "quat", "vel", "q", "qd", "anchor", "time")
GOLDEN = np.load(Path(__file__).parent / "data" / "golden.npz")
OUTCOME_FIELDS = ("score", "surrogate", "speed", "distance", "time", "max_roll")
FLAG_FIELDS = ("fell", "blew_up", "completed")


def golden_state(prefix: str, recorded: bool = False) -> sj.State:
    """The golden states under ``prefix`` in the batch-last layout.

    Stored ``(B, ...)`` (or ``(B, T, ...)`` when ``recorded``); returned ``(..., B)`` (or
    ``(T, ..., B)``, as :attr:`sj.Trajectory.states`), the anchor's component axis first.
    """
    lead = 1 if recorded else 0
    out = {}
    for f in FIELDS:
        x = GOLDEN[f"{prefix}/{f}"]
        if f == "anchor":
            x = np.moveaxis(x, -1, 1 + lead)  # (B, [T,] 3, nb, P)
        out[f] = jnp.asarray(np.moveaxis(x, 0, -1))
    return sj.State(**out)


def golden_torques(prefix: str):
    """Stored (B, n, nj) -> (n, nj, B)."""
    return jnp.asarray(np.transpose(GOLDEN[f"{prefix}/torques"], (1, 2, 0)))


def _batch(system, B, seed, clearance=0.02, qmax=1.2, vel_scale=0.5):
    """B different states (batch (B,)): random bends, base velocities, slightly above the terrain."""
    rng = np.random.default_rng(seed)
    nj = system.spec.n_joints
    q = rng.uniform(-qmax, qmax, (B, nj)).T
    vel = rng.normal(0, vel_scale, (B, 6)).T
    return sj.initial_state(system, clearance=clearance, q=q, vel=vel, batch_shape=(B,))


def _assert_states_close(ref, got, rtol):
    for name in FIELDS:
        a, b = np.asarray(getattr(ref, name)), np.asarray(getattr(got, name))
        assert a.shape == b.shape, (name, a.shape, b.shape)
        scale = max(1.0, float(np.max(np.abs(a))))
        np.testing.assert_allclose(b, a, rtol=rtol, atol=rtol * scale, err_msg=name)


def test_state_layout_and_helpers():
    """The batch-last layout: shapes, lanes, stacking and frames round-trip exactly."""
    system = sj.make_system(dtype=F64)
    s = golden_state("slope/init")
    assert sj.check_state(system, s) == (3,) and s.batch_shape == (3,)
    assert s.pos.shape == (3, 3) and s.anchor.shape == (3, 10, 8, 3) and s.q.shape == (9, 3) and s.time.shape == (3,)
    np.testing.assert_array_equal(s.anchor[:, 4, 5, 1], GOLDEN["slope/init/anchor"][1, 4, 5])
    lanes = [s.lane(i) for i in range(3)]
    assert lanes[0].batch_shape == () and lanes[0].anchor.shape == (3, 10, 8)
    back = stack_states(lanes)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(back, name), getattr(s, name), err_msg=name)
    rep = sj.broadcast_state(lanes[1], (2, 5))
    assert rep.batch_shape == (2, 5) and rep.anchor.shape == (3, 10, 8, 2, 5)
    np.testing.assert_array_equal(rep.lane((1, 3)).q, s.q[:, 1])
    # frames: records (T, ...) of one worm -> a State with batch (T,), optionally with frame 0 first.
    rec = golden_state("slope/rec", recorded=True)
    one = jax.tree_util.tree_map(lambda x: x[..., 2], rec)  # candidate 2's records, leaves (T, ...)
    fr = frames(one, first=lanes[2])
    assert fr.batch_shape == (21,) and fr.anchor.shape == (3, 10, 8, 21)
    np.testing.assert_array_equal(fr.lane(0).pos, s.pos[:, 2])
    np.testing.assert_array_equal(fr.lane(20).qd, GOLDEN["slope/rec/qd"][2, 19])


@pytest.mark.parametrize("fast_math", [False, True])
def test_slope_200_steps_matches_golden(fast_math):
    """200 steps on a slope with contact, sticking anchors and joint limits engaged, compiled
    plain and with :data:`snakejax.physics.algebra.FAST_MATH_OPTIONS` (what ``evaluate`` runs);
    every recorded (10th) state is compared."""
    system = sj.make_system(terrain=sj.Plane(0.2), dtype=F64)
    s0 = golden_state("slope/init")
    tq = golden_torques("slope")
    assert tq.shape == (200, 9, 3)
    traj = al.jit(lambda s, t: sj.simulate(system, s, t, 2e-3, 200, stride=10), fast_math=fast_math)(s0, tq)
    ref = golden_state("slope/rec", recorded=True)
    assert traj.states.pos.shape == (20, 3, 3) and traj.states.anchor.shape == (20, 3, 10, 8, 3)
    _assert_states_close(ref, traj.states, 1e-9)
    _assert_states_close(jax.tree_util.tree_map(lambda x: x[-1], ref), traj.final, 1e-9)
    np.testing.assert_allclose(traj.max_depth, GOLDEN["slope/max_depth"], rtol=1e-9)
    np.testing.assert_array_equal(traj.blew_up, [False, False, False])
    np.testing.assert_array_equal(traj.blowup_time, [np.inf] * 3)
    # The scenario exercised what it should.
    q = np.asarray(traj.states.q)
    assert np.any(np.abs(q) > system.spec.joint_limit), "joint limits not reached"
    assert float(np.min(traj.max_depth)) > 0, "no contact"
    fr = frames(traj.states)  # batch (3, 20): candidates, then time
    pts = jnp.stack(point_positions(Params(system, 2), sj.forward_kinematics(system, fr)))
    assert pts.shape == fr.anchor.shape == (3, 10, 8, 3, 20)
    slip = np.linalg.norm(np.asarray(fr.anchor - pts), axis=0)  # (nb, P, 3, 20)
    assert (slip > 1e-6).any(), "no friction anchor away from its point"
    # A sticking anchor stays where it is (bit for bit) while its point is in contact; an anchor
    # off contact follows its point.  Some anchors held over 10 steps, with the spring stretched.
    anchor = np.asarray(fr.anchor)
    held = np.all(anchor[..., 1:] == anchor[..., :-1], axis=0)  # (nb, P, 3, 19)
    assert held.any(), "no friction anchor engaged"
    assert np.all(slip[..., 1:][held] > 1e-7), "a held anchor should stretch its spring"
    assert not held.all()


@pytest.mark.parametrize("fast_math", [False, True])
def test_general_axes_velocity_friction_and_blowup_match_golden(fast_math):
    """Non-default joint axes, hinge height and the velocity friction model (generic code
    path); with fast math, NaN/inf semantics are kept, so the blow-up is still caught."""
    spec = sj.WormSpec(n_segments=4, n_muscles=2, joint_axes=((0, 1, 0), (0, 0.6, 0.8), (1, 1, 0)), hinge_height=0.2)
    system = sj.make_system(spec, contact=sj.ContactParams(friction_model="velocity"), terrain=sj.Plane(-0.1), dtype=F64)
    s0 = golden_state("axes/init")
    tq = golden_torques("axes")
    assert tq.shape == (60, 3, 3)
    traj = al.jit(lambda s, t: sj.simulate(system, s, t, 2e-3, 60), fast_math=fast_math)(s0, tq)
    np.testing.assert_array_equal(traj.blew_up, GOLDEN["axes/blew_up"])
    assert list(np.asarray(traj.blew_up)) == [False, False, True]
    np.testing.assert_allclose(traj.blowup_time, GOLDEN["axes/blowup_time"], rtol=1e-9)
    assert np.isinf(np.asarray(traj.blowup_time)[:2]).all() and np.isfinite(float(traj.blowup_time[2]))
    _assert_states_close(golden_state("axes/final"), traj.final, 1e-9)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(traj.final))
    with pytest.raises(FloatingPointError, match="blew up"):
        traj.raise_if_blew_up()


def test_step_with_depth_matches_golden():
    """One step of a 3-segment worm pressed 1 % into a slope, with its penetration depth."""
    system = sj.make_system(sj.WormSpec(n_segments=3, n_muscles=2), terrain=sj.Plane(0.15), dtype=F64)
    s0 = golden_state("step/init")
    tau = jnp.asarray(GOLDEN["step/tau"].T)  # (nj, B)
    (new, d), plain = jax.jit(
        lambda s, t: (sj.physics.step_with_depth(system, s, t, 2e-3), sj.step(system, s, t, 2e-3))
    )(s0, tau)
    _assert_states_close(golden_state("step/new"), new, 1e-12)
    np.testing.assert_allclose(d, GOLDEN["step/depth"], rtol=1e-12, atol=1e-15)
    assert float(np.min(GOLDEN["step/depth"])) > 0  # every candidate in contact
    _assert_states_close(new, plain, 1e-15)  # sj.step is the same step without the depth


def test_objective_outcomes_match_golden():
    """The march/pause objective on a 4-segment worm, hard and smooth (PD) switching.

    Phase lengths are not multiples of dt: at exact multiples the switch test
    ``elapsed >= march_time`` is a tie decided by the last bit of the time.
    """
    spec = sj.WormSpec(n_segments=4, n_muscles=3)
    system = sj.make_system(spec, terrain=sj.Plane(0.05), dtype=F64)
    layout = ControllerLayout(n_muscles=3)
    thetas = jnp.asarray(GOLDEN["objective/thetas"])
    dt = 2e-3
    gaits = {
        "hard": GaitConfig(march_time=0.301, max_pause=0.201),
        "smooth": GaitConfig(march_time=0.301, max_pause=0.201, pause="pd", switching="smooth"),
    }
    for name, gait in gaits.items():
        cfg = ObjectiveConfig(gait=gait, n_cycles=2)
        n = sj.horizon_steps(cfg, dt)
        out = sj.rollout(system, thetas, dt, n, layout=layout, config=cfg)
        for f in OUTCOME_FIELDS:
            got = getattr(out, f)
            assert got.shape == (3,), (name, f)
            np.testing.assert_allclose(got, GOLDEN[f"objective/{name}/{f}"], rtol=1e-9, atol=1e-12, err_msg=f"{name} {f}")
        np.testing.assert_allclose(out.body_lengths_per_s, out.speed / spec.length, rtol=1e-12)
        for f in FLAG_FIELDS:
            np.testing.assert_array_equal(getattr(out, f), GOLDEN[f"objective/{name}/{f}"], err_msg=f"{name} {f}")
        assert np.all(np.asarray(out.completed))
        assert np.all(np.asarray(out.speed) != 0)


@pytest.mark.slow  # ~30 s; float32 lanes are also checked in test_kernel.py and test_evaluate.py (batch size and position)
def test_batch_position_independence_float32():
    """One candidate in lanes 0, 5, 9, 13 of a batch of 16 and in a batch of 32: bit-identical."""
    system = sj.make_system(sj.WormSpec(n_segments=5, n_muscles=2), dtype=jnp.float32)
    n, nj = 40, 4
    others = _batch(system, 32, 6, clearance=0.0)
    target = _batch(system, 1, 7, clearance=0.0)
    rng = np.random.default_rng(8)
    tq_others = jnp.asarray(rng.normal(0, 20, (n, nj, 32)), jnp.float32)
    tq_target = jnp.asarray(rng.normal(0, 20, (n, nj, 1)), jnp.float32)
    run = jax.jit(lambda s, tq: sj.simulate(system, s, tq, 2e-3, n).final)

    def place(B, lane):
        s = jax.tree_util.tree_map(lambda o, t: o[..., :B].at[..., lane].set(t[..., 0]), others, target)
        return s, tq_others[..., :B].at[..., lane].set(tq_target[..., 0])

    results = []
    for B, lane in ((16, 0), (16, 5), (16, 9), (16, 13), (32, 0), (32, 21)):
        out = run(*place(B, lane))
        assert out.batch_shape == (B,) and out.pos.dtype == jnp.float32
        results.append({k: np.asarray(getattr(out, k))[..., lane] for k in FIELDS})
    for r in results[1:]:
        for k in FIELDS:
            np.testing.assert_array_equal(r[k], results[0][k], err_msg=k)
    assert np.all(np.isfinite(results[0]["pos"]))
    assert float(np.abs(results[0]["q"] - np.asarray(target.q)[:, 0]).max()) > 1e-3  # it moved


def test_single_candidate_equals_the_same_candidate_in_a_batch_f64():
    """Batch shape () and one lane of a (4,) batch (with its own dt) agree to rounding, under a
    torque array and under a function of time, recorded every step."""
    system = sj.make_system(sj.WormSpec(n_segments=3, n_muscles=2), terrain=sj.Plane(0.1), dtype=F64)
    B, n = 4, 40
    states = _batch(system, B, 11, clearance=0.005, qmax=0.8)
    dts = np.array([2e-3, 1.5e-3, 1e-3, 2.5e-3])
    tq = jnp.asarray(np.random.default_rng(12).normal(0, 15, (n, 2, B)))
    amp = jnp.array([5.0, 10.0, 20.0, 30.0])

    def wave(t):  # t (*batch) -> (nj, *batch); the amplitude per candidate only in the batch run
        a = amp if jnp.ndim(t) else 1.0
        return jnp.stack([a * jnp.sin(2 * jnp.pi * t / 0.3), -a * jnp.cos(2 * jnp.pi * t / 0.3)])

    run = jax.jit(lambda s, p, dt: sj.simulate(system, s, p, dt, n, stride=1))
    run_fn = jax.jit(lambda s, dt, a: sj.simulate(system, s, lambda t: a * wave(t), dt, n, stride=1))
    batched = run(states, tq, jnp.asarray(dts))
    batched_fn = jax.jit(lambda s, dt: sj.simulate(system, s, wave, dt, n, stride=1))(states, jnp.asarray(dts))
    assert batched.states.q.shape == (n, 2, B) and batched.max_depth.shape == (B,)
    assert float(np.min(batched.max_depth)) > 0  # in contact
    for i in range(B):
        one = run(states.lane(i), tq[..., i], dts[i])
        assert one.final.batch_shape == () and one.states.q.shape == (n, 2)
        lane = jax.tree_util.tree_map(lambda x, i=i: x[..., i], batched.states)
        _assert_states_close(lane, one.states, 1e-11)
        np.testing.assert_allclose(one.final.time, n * dts[i], rtol=1e-14)
        np.testing.assert_allclose(one.max_depth, batched.max_depth[i], rtol=1e-11)
        assert bool(one.blew_up) == bool(batched.blew_up[i]) is False
        one_fn = run_fn(states.lane(i), dts[i], amp[i])
        _assert_states_close(jax.tree_util.tree_map(lambda x, i=i: x[..., i], batched_fn.states), one_fn.states, 1e-11)


@pytest.mark.slow  # ~45 s; gradients vs differences stay in test_kernel, test_terrain and test_simulator_api
def test_gradient_matches_finite_differences_f64():
    """Reverse mode through ``simulate(remat=True)`` (checkpointed blocks) equals a central
    difference, on the ground."""
    spec = sj.WormSpec(n_segments=3, n_muscles=2)
    system = sj.make_system(spec, terrain=sj.Plane(0.1), dtype=F64)
    s = _batch(system, 2, 9, clearance=0.0, qmax=0.5)
    t = jnp.arange(50) * 2e-3
    shape = jnp.stack([jnp.sin(2 * jnp.pi * t / 0.4 + k) for k in range(2)], axis=1)  # (50, nj)

    def loss(a):
        tq = a * shape[:, :, None] * jnp.array([1.0, 0.7])
        traj = sj.simulate(system, s, tq, 2e-3, 50, stride=25, remat=True)
        out = traj.final
        return jnp.sum(out.pos[0] + 0.3 * out.pos[2]) + jnp.sum(out.q**2) + jnp.sum(traj.states.qd[0])

    a0 = 12.0
    g = jax.jit(jax.grad(loss))(a0)
    h = 1e-4
    f = jax.jit(loss)
    fd = (f(a0 + h) - f(a0 - h)) / (2 * h)
    assert np.isfinite(g) and abs(float(g)) > 1e-6
    np.testing.assert_allclose(float(g), float(fd), rtol=1e-5)


class WrongShape(sj.Policy):
    """A closed-loop program returning torques of the wrong shape."""

    def __call__(self, t, state, kin, carry):
        return jnp.zeros((9, 3), state.q.dtype), carry


def test_errors_at_the_boundary():
    system = sj.make_system(dtype=F64)
    s = _batch(system, 2, 0)
    zeros = jnp.zeros((5, 9, 2))
    with pytest.raises(ValueError, match=r"tau must have shape \(n_joints, \*batch\) = \(9, 2\)"):
        sj.step(system, s, jnp.zeros((2, 9)), 2e-3)
    with pytest.raises(ValueError, match=r"tau must have shape \(n_joints, \*batch\) = \(9,\)"):
        sj.step(system, s.lane(0), jnp.zeros((9, 2)), 2e-3)
    with pytest.raises(ValueError, match=r"State.q must have shape \(9, 2\)"):
        sj.step(system, eqx.tree_at(lambda x: x.q, s, jnp.zeros((2, 9))), jnp.zeros((9, 2)), 2e-3)
    with pytest.raises(ValueError, match=r"State.anchor must have shape \(3, 10, 8, 2\)"):
        sj.simulate(system, eqx.tree_at(lambda x: x.anchor, s, jnp.zeros((2, 10, 8, 3))), zeros, 2e-3, 5)
    with pytest.raises(ValueError, match=r"State.pos must have shape \(3, 2\)"):  # batch from time: (2,)
        sj.simulate(system, eqx.tree_at(lambda x: x.pos, s, jnp.zeros((2, 3))), zeros, 2e-3, 5)
    with pytest.raises(
        ValueError, match=r"torque array must have shape \(n_steps, n_joints, \*batch\) = \(5, 9, 2\) \(batch last\)"
    ):
        sj.simulate(system, s, jnp.zeros((5, 2, 9)), 2e-3, 5)
    with pytest.raises(ValueError, match="torque array contains NaN or inf"):
        sj.simulate(system, s, zeros.at[3, 1, 0].set(jnp.inf), 2e-3, 5)
    with pytest.raises(ValueError, match=r"torque program must return shape \(n_joints, \*batch\) = \(9, 2\)"):
        sj.simulate(system, s, WrongShape(), 2e-3, 5)
    for bad in (-1.0, 0.0, float("nan"), np.array([2e-3, -1e-3])):
        with pytest.raises(ValueError, match="dt must be positive and finite"):
            sj.simulate(system, s, zeros, bad, 5)
    with pytest.raises(ValueError, match="dt must be positive and finite"):
        sj.step(system, s, jnp.zeros((9, 2)), -1.0)
    with pytest.raises(ValueError, match=r"dt must be a scalar or have the batch shape \(2,\)"):
        sj.simulate(system, s, zeros, np.full(3, 2e-3), 5)
    with pytest.raises(ValueError, match="n_steps must be a positive integer"):
        sj.simulate(system, s, zeros, 2e-3, 0)
    with pytest.raises(ValueError, match="stride must be a positive integer dividing n_steps=5"):
        sj.simulate(system, s, zeros, 2e-3, 5, stride=2)
    with pytest.raises(ValueError, match=r"method must be one of \('semi_implicit', 'rk4'\)"):
        sj.simulate(system, s, zeros, 2e-3, 5, method="euler")
    with pytest.raises(ValueError, match=r"method must be one of \('semi_implicit', 'rk4'\)"):
        sj.step(system, s, jnp.zeros((9, 2)), 2e-3, method="implicit")
    with pytest.raises(TypeError, match="expected a snakejax State"):
        sj.step(system, {f: getattr(s, f) for f in FIELDS}, jnp.zeros((9, 2)), 2e-3)
    with pytest.raises(TypeError, match="expected a snakejax State"):
        sj.simulate(system, tuple(getattr(s, f) for f in FIELDS), zeros, 2e-3, 5)
    with pytest.raises(ValueError, match="State.quat must be a unit quaternion"):
        sj.step(system, eqx.tree_at(lambda x: x.quat, s, 2 * s.quat), jnp.zeros((9, 2)), 2e-3)
    with pytest.raises(ValueError, match="State.pos contains NaN or inf"):
        sj.step(system, eqx.tree_at(lambda x: x.pos, s, s.pos.at[1, 1].set(jnp.nan)), jnp.zeros((9, 2)), 2e-3)
    for theta in (jnp.zeros(27), jnp.zeros((2, 27)), jnp.zeros(()), jnp.zeros((28, 2))):
        with pytest.raises(ValueError, match=r"theta must have shape \(\*batch, 28\) \(candidates × parameters\)"):
            sj.rollout(system, theta, 2e-3, 10)
    with pytest.raises(ValueError, match=r"state batch \(2,\) does not match the controllers' batch \(3,\)"):
        sj.rollout(system, jnp.zeros((3, 28)), 2e-3, 10, state=s)
    assert math.isfinite(float(system.blowup_speed))


def test_torque_function_of_wrong_shape_is_named():
    system = sj.make_system(sj.WormSpec(n_segments=3, n_muscles=1))
    s0 = sj.initial_state(system)
    with pytest.raises(ValueError, match=r"torque function must return shape \(n_joints,\) or \(n_joints, \*batch\)"):
        sj.simulate(system, s0, lambda t: jnp.zeros(5), 1e-3, 2)
