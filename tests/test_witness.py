"""The MuJoCo witness: its model of the worm and ground, its state conversion, and a shipped gait
that keeps its speed in MuJoCo.

The witness (:mod:`snakejax.task.witness`) rebuilds the worm in MuJoCo and drives it with
snakejax's own gait code, so what it measures is only as good as (1) the MJCF ground matching
the terrain, (2) MuJoCo's state read back as the snakejax state the gait sees, and (3)
self-collision and joint ranges actually being on.  Each is checked here against MuJoCo's own
functions (``mj_ray``, ``mj_forward`` body poses, the contact list).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax import witness
from snakejax.model.mjcf import load_hfield, terrain_hfield, worm_mjcf
from snakejax.model.terrain import make_terrain
from snakejax.physics.kinematics import Kinematics
from snakejax.physics.params import Params
from snakejax.witness.mujoco import MujocoEngine

mujoco = pytest.importorskip("mujoco")


def _ground_heights(model, data, xy):
    """MuJoCo's ground height under each (x, y), by a ray cast straight down onto the ground geom."""
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    out = []
    for x, y in xy:
        hit = np.zeros(1, np.int32)
        top = 50.0
        dist = mujoco.mj_ray(model, data, np.array([x, y, top]), np.array([0.0, 0.0, -1.0]), None, 1, -1, hit)
        assert hit[0] == gid, "the ray must land on the ground (the worm is elsewhere)"
        out.append(top - dist)
    return np.asarray(out)


@pytest.mark.parametrize("kind,slope", [("slope", 0.2), ("slope", -0.1), ("bumps", 0.1)])
def test_mujoco_ground_is_the_terrain(kind, slope):
    """The tilted plane is exact; the height field sampled from a bump field is within the
    linear interpolation error of its 0.05 grid (bumps 0.05 high, 0.5 wide)."""
    terrain = make_terrain(kind, slope, seed=3) if kind == "bumps" else make_terrain(kind, slope)
    hf = terrain_hfield(terrain, half_extent=6.0, spacing=0.05) if kind == "bumps" else None
    spec = sj.WormSpec()
    model = mujoco.MjModel.from_xml_string(worm_mjcf(spec, 1e-3, ground=True, slope=slope, hfield=hf))
    if hf is not None:
        load_hfield(model, hf)
    data = mujoco.MjData(model)
    data.qpos[:3] = (0.0, 0.0, 20.0)  # the worm out of the way, high above the ground
    mujoco.mj_forward(model, data)
    xy = np.random.default_rng(0).uniform(-5.0, 5.0, (100, 2))
    xy = xy[np.abs(xy[:, 1]) > 1.0]  # beside the worm's footprint
    got = _ground_heights(model, data, xy)
    want = np.asarray(terrain.height(xy[:, 0], xy[:, 1]))
    np.testing.assert_allclose(got, want, atol=1e-6 if hf is None else 1e-3)


def _random_state(system, seed):
    rng = np.random.default_rng(seed)
    nj = system.spec.n_joints
    q = jnp.asarray(rng.uniform(-1.2, 1.2, nj))
    qd = jnp.asarray(rng.normal(0, 1, nj))
    vel = jnp.asarray(rng.normal(0, 1, 6))
    s = sj.initial_state(system, clearance=3.0, q=q, qd=qd, vel=vel)
    quat = rng.normal(size=4)
    return eqx.tree_at(lambda x: x.quat, s, jnp.asarray(quat / np.linalg.norm(quat)))


@pytest.mark.parametrize("spec", [sj.WormSpec(), sj.WormSpec.pitch_yaw()], ids=["pitch", "pitch_yaw"])
def test_state_round_trip_and_body_poses(spec):
    """A snakejax state written into MuJoCo reads back unchanged, and MuJoCo's body positions and
    velocities equal snakejax's kinematics of it (pitch and yaw hinges)."""
    x64 = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        system = sj.make_system(spec, dtype=jnp.float64)
        states = [_random_state(system, s) for s in range(3)]
        batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x, -1), *states)
        engine = MujocoEngine(spec, sj.Plane(0.0), 1.0, witness.MujocoSetup(), len(states))
        model, datas = engine.model, engine.datas
        engine.reset(batch)
        back = engine.read()
        for name in ("pos", "quat", "vel", "q", "qd"):
            np.testing.assert_allclose(back[name], getattr(batch, name), atol=1e-12, err_msg=name)
        kin = Kinematics(Params(system, 1), batch)
        for i, d in enumerate(datas):
            mujoco.mj_forward(model, d)
            for b in range(spec.n_segments):
                body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"seg{b}")
                np.testing.assert_allclose(d.xpos[body], [float(kin.p[b][k][i]) for k in range(3)], atol=1e-10)
                # MuJoCo's body velocity [ω; v] in the body frame, at the body origin (the COM)
                v = np.zeros(6)
                mujoco.mj_objectVelocity(model, d, mujoco.mjtObj.mjOBJ_BODY, body, v, 1)
                np.testing.assert_allclose(v, [float(kin.v[b][k][i]) for k in range(6)], atol=1e-9)
    finally:
        jax.config.update("jax_enable_x64", x64)  # as the other modules of this process set it


def test_ode_state_round_trip():
    """A snakejax state (tilted base, bent pitch and yaw joints, moving) set into ODE's bodies
    reads back as the same generalized state: ODE's hinge angles and rates are snakejax's q, q̇."""
    from snakejax.witness import ode

    reason = ode.ode_unavailable()
    if reason:
        pytest.skip(reason)
    x64 = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        spec = sj.WormSpec.pitch_yaw()
        system = sj.make_system(spec, dtype=jnp.float64)
        states = [_random_state(system, s) for s in range(3)]
        batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x, -1), *states)
        engine = ode.OdeEngine(spec, sj.Plane(0.0), 1.0, ode.OdeSetup(), len(states))
        engine.reset(batch)
        back = engine.read()
        back["quat"] = back["quat"] * np.sign(np.sum(back["quat"] * np.asarray(batch.quat), 0))  # q ≡ −q
        for name in ("pos", "quat", "vel", "q", "qd"):
            np.testing.assert_allclose(back[name], getattr(batch, name), atol=1e-9, err_msg=name)
    finally:
        jax.config.update("jax_enable_x64", x64)  # as the other modules of this process set it


def _contact_pairs(model, data) -> set[tuple[int, int]]:
    pairs = set()
    for c in data.contact[: data.ncon]:
        a, b = sorted((int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2])))
        pairs.add((a - 1, b - 1))  # body 0 is the world
    return pairs


def test_self_collision_and_joint_ranges_are_on():
    """A worm folded onto itself: MuJoCo finds contacts between non-adjacent segments only with
    self-collision on, never between hinged neighbours; the hinges carry ±joint_limit ranges."""
    spec = sj.WormSpec(n_segments=5, n_muscles=1)
    q = np.array([0.0, math.pi / 2 + 0.05, math.pi / 2 + 0.05, 0.0])  # segment 3 pressed into segment 0
    found = {}
    for on in (True, False):
        model = mujoco.MjModel.from_xml_string(worm_mjcf(spec, 1e-3, ground=True, joint_ranges=True,
                                                         self_collision=on))
        data = mujoco.MjData(model)
        data.qpos[:3] = (0.0, 0.0, 3.0)
        data.qpos[7:] = q
        mujoco.mj_forward(model, data)
        found[on] = _contact_pairs(model, data)
        np.testing.assert_allclose(model.jnt_range[1:], [[-spec.joint_limit, spec.joint_limit]] * spec.n_joints)
        assert model.jnt_limited[1:].all()
    assert found[True] and all(b - a > 1 for a, b in found[True]), found[True]
    assert not found[False]


def test_bad_setup_is_refused():
    with pytest.raises(ValueError, match="contact must be one of"):
        witness.MujocoSetup(contact="rubber")
    with pytest.raises(ValueError, match="dt must be positive"):
        witness.MujocoSetup(dt=-1e-3)
    saved = sj.resolve_controller("docs/controllers/slope02_wave_seed1.json")
    with pytest.raises(ValueError):
        witness.mujoco_evaluate(np.full(saved.layout.n_params + 1, 0.5), spec=saved.spec, layout=saved.layout)


@pytest.mark.parametrize("engine", ["mujoco_stiff", "ode"])
def test_a_shipped_gait_keeps_its_speed_in_outside_engines(engine):
    """Three copies of a shipped gait on the 15-s objective keep at least 70 % of their snakejax
    speed in MuJoCo (self-collision, joint ranges, stiff contact) and in ODE (self-collision,
    stops, 1 ms)."""
    import pathlib
    import sys

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))
    from common import nudged

    saved = sj.resolve_controller(WITNESS_GAIT)
    thetas = nudged(saved.params, saved.layout, 1e-4, 3, seed=0)
    ours = np.asarray(sj.evaluate(thetas, spec=saved.spec, layout=saved.layout).score)
    if engine == "ode":
        from snakejax.witness import ode

        reason = ode.ode_unavailable()
        if reason:
            pytest.skip(reason)
        theirs = ode.ode_evaluate(thetas, spec=saved.spec, layout=saved.layout)
    else:
        theirs = witness.mujoco_evaluate(thetas, spec=saved.spec, layout=saved.layout,
                                         setup=witness.MujocoSetup(contact="stiff"))
    assert not theirs.blew_up.any() and theirs.completed.all()
    assert ours.mean() > 0.3
    assert theirs.score.mean() >= 0.7 * ours.mean(), (theirs.score, ours)


WITNESS_GAIT = "docs/controllers/slope02_wave_seed1.json"
