"""Self-collision: analytic box–box cases, parity with MuJoCo and an independent numpy test,
a folded worm that stays solid, gradients through a self-contact, joint stops that hold."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax.physics import collision as co
from snakejax.task import solidity

jax.config.update("jax_enable_x64", True)

LAW = (5.0e3, 0.0, 1.0, 0.01)  # k, c, mu, eps: no damping, so a static force is k·depth


def rot(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def box(R, p):
    R = [[jnp.asarray(R[i][j]) for j in range(3)] for i in range(3)]
    z = [jnp.zeros(())] * 3
    return R, [jnp.asarray(c) for c in p], z, z


def contact_of(RA, pA, RB, pB):
    F, MA, MB, depth = co.pair_contact(0.5, LAW, box(RA, pA), box(RB, pB))
    _, n, is_edge, _, _, _, _, _ = co.separation(0.5, box(RA, pA)[:2], box(RB, pB)[:2])
    return np.array(F), np.array(MA), np.array(MB), float(depth), np.array(n), bool(is_edge)


def test_face_to_face():
    # B rests on A's top face, shifted sideways by (0.2, 0.1): four corners of B's bottom face
    # lie over A (two of them clamped onto A's rim), each 0.1 deep.
    F, MA, MB, depth, n, is_edge = contact_of(np.eye(3), [0, 0, 0], np.eye(3), [0.2, 0.1, 0.9])
    assert depth == pytest.approx(0.1, abs=1e-12)
    np.testing.assert_allclose(n, [0, 0, 1], atol=1e-12)
    assert not is_edge
    np.testing.assert_allclose(F, [0, 0, 4 * LAW[0] * 0.1], atol=1e-9)


def test_edge_to_edge():
    # A's edge along x on top (A turned 45° about x), B's edge along y below it (B turned 45°
    # about y), centres on the z axis 0.05 closer than touching: one point, normal +z.
    h = np.sqrt(2) / 2
    RA, RB = rot([1, 0, 0], np.pi / 4), rot([0, 1, 0], np.pi / 4)
    F, MA, MB, depth, n, is_edge = contact_of(RA, [0, 0, 0], RB, [0, 0, 2 * h - 0.05])
    assert is_edge
    assert depth == pytest.approx(0.05, abs=1e-12)
    np.testing.assert_allclose(n, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(F, [0, 0, LAW[0] * 0.05], atol=1e-8)
    np.testing.assert_allclose(MA, 0, atol=1e-8)  # the point lies on the line of centres
    np.testing.assert_allclose(MB, 0, atol=1e-8)


def test_corner_to_face():
    # B stands on one corner (its body diagonal along z) above A's top face, 0.03 deep, and
    # off-centre: the force is A's face normal times k·depth, at the corner.
    diag = np.array([1.0, 1.0, 1.0]) / np.sqrt(3)
    axis = np.cross(diag, [0, 0, 1])
    RB = rot(axis, np.arccos(diag[2]))
    np.testing.assert_allclose(RB @ diag, [0, 0, 1], atol=1e-12)
    pB = np.array([0.1, -0.2, 0.5 + np.sqrt(3) / 2 - 0.03])
    F, MA, MB, depth, n, is_edge = contact_of(np.eye(3), [0, 0, 0], RB, pB)
    assert not is_edge
    assert depth == pytest.approx(0.03, abs=1e-12)
    np.testing.assert_allclose(n, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(F, [0, 0, LAW[0] * 0.03], atol=1e-8)
    corner = pB - np.sqrt(3) / 2 * np.array([0, 0, 1])
    point = corner + [0, 0, 0.015]  # halfway between the two surfaces
    np.testing.assert_allclose(MB, np.cross(point - pB, F), atol=1e-8)
    np.testing.assert_allclose(MA, -np.cross(point, F), atol=1e-8)


def test_separated_and_adjacent_pairs_carry_nothing():
    F, MA, MB, depth, _, _ = contact_of(np.eye(3), [0, 0, 0], rot([1, 2, 3], 0.7), [0, 0, 1.9])
    assert depth == 0 and np.all(F == 0) and np.all(MA == 0)
    assert co.pairs(4) == [(0, 2), (1, 3), (0, 3)]
    assert sj.make_system(sj.WormSpec(n_segments=2, n_muscles=1)).self_contact is None
    assert sj.make_system(sj.WormSpec(self_collision=False)).self_contact is None


def engine_depths(system, state):
    nb = system.spec.n_segments
    kin = sj.forward_kinematics(system, state)

    def split(x):
        return co.split_pairs(x, nb)

    RA, RB = [[None] * 3 for _ in range(3)], [[None] * 3 for _ in range(3)]
    for a in range(3):
        for b in range(3):
            RA[a][b], RB[a][b] = split(kin.Rst[a][b])
    pA, pB = zip(*[split(x) for x in kin.pst], strict=True)
    return np.asarray(co.separation(0.5 * system.spec.side, (RA, list(pA)), (RB, list(pB)))[0]).T


@pytest.mark.parametrize("joints", ["pitch", "pitch-yaw"])
def test_random_poses_match_mujoco_and_numpy(joints):
    mujoco = pytest.importorskip("mujoco")
    from snakejax.model.mjcf import worm_mjcf

    spec = sj.WormSpec() if joints == "pitch" else sj.WormSpec.pitch_yaw()
    system = sj.make_system(spec, dtype="float64")
    rng = np.random.default_rng(7)
    T = 300
    q = rng.uniform(-np.pi / 2, np.pi / 2, (spec.n_joints, T))
    state = sj.initial_state(system, q=q, batch_shape=(T,))
    eng = engine_depths(system, state)
    R, p = solidity.segment_poses(system, state)
    ref = solidity.pair_overlaps(R, p, spec.side)
    model = mujoco.MjModel.from_xml_string(worm_mjcf(spec, 1e-3).replace('<flag contact="disable"/>', ""))
    data = mujoco.MjData(model)
    index = {pair: k for k, pair in enumerate(co.pairs(spec.n_segments))}
    mj = np.zeros_like(eng)
    for t in range(T):
        data.qpos[:] = np.r_[0, 0, 0, 1, 0, 0, 0, q[:, t]]
        mujoco.mj_forward(model, data)
        for c in data.contact[: data.ncon]:
            pair = tuple(sorted(int(model.geom_bodyid[g]) - 1 for g in (c.geom1, c.geom2)))
            mj[t, index[pair]] = max(mj[t, index[pair]], -c.dist)
    assert (mj > 0).sum() >= 10  # the poses do collide
    np.testing.assert_array_equal(eng > 1e-9, mj > 1e-9)
    np.testing.assert_allclose(eng, mj, atol=1e-3)
    np.testing.assert_allclose(eng, ref, atol=1e-9)


def curl(system, seconds=1.0, torque=-40.0, dt=5e-4):
    """Every joint driven at ``torque`` (negative: nose up): the worm rolls itself up."""
    nj = system.spec.n_joints
    n = int(round(seconds / dt))
    program = lambda t: jnp.full((nj,) + jnp.shape(t), torque)  # noqa: E731
    return sj.simulate(system, sj.initial_state(system), program, dt, n, stride=20)


def frames(traj):
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, -1), traj.states)


def test_folded_worm_keeps_its_cubes_apart():
    spec = sj.WormSpec.solid(n_segments=6, n_muscles=2)
    solid, ghost = (sj.make_system(sj.WormSpec.solid(n_segments=6, n_muscles=2, self_collision=s)) for s in (True, False))
    a_solid = solidity.audit(solid, frames(curl(solid)))
    a_ghost = solidity.audit(ghost, frames(curl(ghost)))
    assert a_ghost["max_overlap"] > 0.3  # without self-collision the roll passes through itself
    assert a_solid["max_overlap"] < solidity.OVERLAP_TOL, a_solid
    assert a_solid["max_stop_excess_deg"] < solidity.STOP_TOL_DEG, a_solid
    assert spec.self_collision


def test_solid_body_and_files():
    spec = sj.WormSpec.solid()
    assert spec.self_collision and spec.stop_law == "one-sided" and spec.limit_stiffness == 1e5
    assert sj.make_system(spec).self_contact is not None
    with pytest.raises(ValueError, match="stop_law"):
        sj.WormSpec(stop_law="soft")
    with pytest.raises(ValueError, match="self_collision"):
        sj.WormSpec(self_collision="yes")
    from snakejax.control.files import spec_from_dict, spec_to_dict

    assert spec_from_dict(spec_to_dict(spec)) == spec
    # A spec written before the body fields existed is the body it was made with.
    old = {k: v for k, v in spec_to_dict(sj.WormSpec()).items() if k not in ("self_collision", "stop_law")}
    assert not spec_from_dict(old).self_collision and spec_from_dict(old).stop_law == "symmetric"


def test_torque_into_stop_holds():
    # The strongest torque the muscles reach (A/2 = 40 per muscle, plus a saturated steering
    # term of A = 80) on every joint of a 4-segment worm lifted off the ground.
    system = sj.make_system(sj.WormSpec.solid(n_segments=4, n_muscles=3, self_collision=False), gravity=0.0)
    traj = sj.simulate(system, sj.initial_state(system, clearance=5.0), lambda t: jnp.full((3,), 120.0), 5e-4, 2000,
                       stride=10)
    q = np.degrees(np.asarray(traj.states.q))
    assert not bool(traj.blew_up)
    assert q.max() > 89.0
    assert q.max() < 90.0 + solidity.STOP_TOL_DEG


def test_gradient_through_self_contact_matches_finite_differences():
    # Two joints of a 3-segment worm floating in zero gravity, folded by a torque u so that
    # segments 0 and 2 press on each other; d(final joint angle)/du by reverse mode and by
    # central differences.
    system = sj.make_system(sj.WormSpec.solid(n_segments=3, n_muscles=1, joint_limit=np.pi), gravity=0.0,
                            dtype="float64")
    state0 = sj.initial_state(system, clearance=5.0, q=[1.6, 1.6])

    def final(u):
        traj = sj.simulate(system, state0, lambda t: jnp.stack([u, u]), 1e-3, 100)
        return traj.final.q[0]

    u0 = 30.0
    value, g = jax.jit(jax.value_and_grad(final))(u0)
    forward = jax.jit(final)
    eps = 1e-4
    fd = (float(forward(u0 + eps)) - float(forward(u0 - eps))) / (2 * eps)
    assert abs(float(g)) > 1e-6
    assert float(g) == pytest.approx(fd, rel=1e-3)
    # The contact is engaged: without self-collision the same fold passes through.
    free = sj.make_system(sj.WormSpec.solid(n_segments=3, n_muscles=1, joint_limit=np.pi, self_collision=False),
                          gravity=0.0, dtype="float64")
    traj = sj.simulate(free, sj.initial_state(free, clearance=5.0, q=[1.6, 1.6]), lambda t: jnp.full((2,), u0), 1e-3,
                       100)
    assert float(traj.final.q[0]) > float(value) + 0.05


def test_kernel_matches_jax_engine_on_the_solid_worm():
    """The fused kernel's self-contact (pairs under bounding-sphere branches) against the JAX
    engine's (every pair computed), float64, on a 5-segment solid worm with one strong muscle on
    every joint, so random controllers curl it onto itself: outcomes within 1e-9, and
    self-collision changes them."""
    from snakejax.control.controller import ControllerLayout
    from snakejax.engine import evaluate as ev
    from snakejax.kernel import build

    if not build.enabled() or build.compiler() is None:
        pytest.skip("no fused kernel here (SNAKEJAX_KERNEL=0 or no C++ compiler)")
    spec = sj.WormSpec.solid(n_segments=5, n_muscles=1)
    layout = ControllerLayout(n_muscles=1, amplitude=240.0)
    th = np.asarray(layout.sample(jax.random.PRNGKey(4), (16,)), np.float64)
    kw = dict(layout=layout, dtype="float64", dt=1e-3, n_steps=400,
              config=sj.ObjectiveConfig(gait=sj.GaitConfig(march_time=0.5, max_pause=0.3), n_cycles=1))
    ref = ev.evaluate(th, spec=spec, engine="jax", **kw)
    ker = ev.evaluate(th, spec=spec, engine="kernel", **kw)
    assert not np.asarray(ref.blew_up).any()
    for name in ("distance", "lateral_drift", "max_roll", "pause_bend"):
        np.testing.assert_allclose(np.asarray(getattr(ker, name)), np.asarray(getattr(ref, name)), rtol=0, atol=1e-9)
    ghost = ev.evaluate(th, spec=sj.WormSpec.solid(n_segments=5, n_muscles=1, self_collision=False), engine="kernel",
                        **kw)
    assert np.max(np.abs(np.asarray(ghost.distance) - np.asarray(ref.distance))) > 1e-3
