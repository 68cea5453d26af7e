"""The MuJoCo witness: its model of the worm and ground, its state conversion, and a shipped gait
that keeps its speed in MuJoCo.

The witness (:mod:`snakejax.task.witness`) rebuilds the worm in MuJoCo and drives it with
snakejax's own gait code, so what it measures is only as good as (1) the MJCF ground matching
the terrain, (2) MuJoCo's state read back as the snakejax state the gait sees, and (3)
self-collision and joint ranges actually being on.  Each is checked here against MuJoCo's own
functions (``mj_ray``, ``mj_forward`` body poses, the contact list).  The ODE witness
(:mod:`snakejax.witness.ode`) is checked the same way where libode is installed: its ground by
ODE's own ray, its height-field contacts against its plane, its state round trip, a gait on bumps.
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


def _ode():
    """:mod:`snakejax.witness.ode`, or skip where ODE cannot be built (no compiler or libode-dev)."""
    from snakejax.witness import ode

    reason = ode.ode_unavailable()
    if reason:
        pytest.skip(reason)
    return ode


def _raised_patch():
    """A :class:`HeightField` 0 but for a smooth patch 0.3 high about (2, −3): a transposed grid
    would put it at (−3, 2), a grid mirrored in y at (2, 3)."""
    x = np.arange(-5.0, 5.01, 0.25)
    X, Y = np.meshgrid(x, x, indexing="ij")
    return sj.HeightField(0.3 * np.exp(-((X - 2.0) ** 2 + (Y + 3.0) ** 2) / 0.5), origin=(-5.0, -5.0),
                          spacing=(0.25, 0.25))


@pytest.mark.parametrize("kind", ["slope", "bumps", "patch"])
def test_ode_ground_is_the_terrain(kind):
    """ODE's ground under rays cast straight down (``dCollide`` of a ray with the ground geom) is the
    terrain: the tilted plane exactly; the height fields sampled from a bump field on a slope (a
    transposed grid would be off by up to slope·|x − y|) and from a raised patch off both axes (a
    transposed or mirrored grid misses it) within the linear interpolation error of the 0.05 grid."""
    ode = _ode()
    terrain = {"slope": sj.Plane(0.2), "bumps": make_terrain("bumps", 0.1, seed=3), "patch": _raised_patch()}[kind]
    engine = ode.OdeEngine(sj.WormSpec(), terrain, 1.0, ode.OdeSetup(hfield_half_extent=6.0), 1)
    xy = np.random.default_rng(0).uniform(-5.0, 5.0, (100, 2))
    xy = np.concatenate([xy, [[2.0, -3.0], [-3.0, 2.0], [2.0, 3.0], [4.5, -4.5], [-4.5, 4.5]]])
    got = np.array([engine.ground_height(x, y) for x, y in xy])
    want = np.asarray(terrain.height(xy[:, 0], xy[:, 1]))
    if kind == "patch":
        assert want[-5] > 0.29 and abs(want[-4]) < 1e-3  # the patch is at (2, -3), not at (-3, 2)
    np.testing.assert_allclose(got, want, atol=1e-6 if kind == "slope" else 1e-3)
    if kind != "slope":
        assert math.isnan(engine.ground_height(7.0, 0.0))  # off the sampled square: no ground


@pytest.mark.parametrize("slope,lift", [(0.0, 0.3), (0.2, 0.0)])
def test_ode_worm_rests_on_a_height_field_as_on_the_plane(slope, lift):
    """With zero torques for 0.3 s a worm resting on the height field sampled from a plane (slope
    ``slope``, raised by ``lift``) stays where it stays on ODE's own plane, raised by ``lift``: the
    box–height-field contacts carry the plane's springs.  ODE finds up to 16 points a box on a height
    field and 4 on a plane, each point the spring k = 5000, so the static sink mg/(n k) of a box of
    mass 1 is between 1.2e-4 (n = 16) and 4.9e-4 (n = 4): the poses agree to 1e-3."""
    ode = _ode()
    import equinox as eqx

    from snakejax.engine.ground import ground_system

    spec = sj.WormSpec(n_segments=5, n_muscles=1)
    plane = sj.Plane(slope)
    x, y = np.arange(-8.0, 12.01, 0.25), np.arange(-4.0, 4.01, 0.25)
    X, _ = np.meshgrid(x, y, indexing="ij")
    field = sj.HeightField(slope * X + lift, origin=(-8.0, -4.0), spacing=(0.25, 0.25))
    start = sj.initial_state(ground_system(spec, sj.ContactParams(), plane, jnp.result_type(float)))
    start = jax.tree_util.tree_map(lambda v: jnp.asarray(v)[..., None], start)
    tau, alive = np.zeros((spec.n_joints, 1)), np.ones(1, bool)
    ends = []
    for terrain, shift in ((plane, 0.0), (field, lift)):
        engine = ode.OdeEngine(spec, terrain, 1.0, ode.OdeSetup(hfield_half_extent=10.0), 1)
        engine.reset(eqx.tree_at(lambda s: s.pos, start, start.pos.at[2].add(shift)))
        for _ in range(300):
            assert not engine.step(tau, alive).any()
        end = engine.read()
        end["pos"][2] -= shift
        ends.append(end)
    for name in ("pos", "quat", "q"):
        np.testing.assert_allclose(ends[1][name], ends[0][name], atol=1e-3, err_msg=name)
    assert np.abs(ends[1]["vel"]).max() < 1e-3


class _Ripples(sj.Terrain):
    """Ripples z = 0.01 sin x: a terrain of no class the ODE witness knows."""

    def height(self, x, y):
        return 0.01 * jnp.sin(jnp.asarray(x))

    def normal(self, x, y):
        hx = 0.01 * jnp.cos(jnp.asarray(x))
        inv = 1.0 / jnp.sqrt(1.0 + hx * hx)
        return -hx * inv, jnp.zeros_like(hx), inv


def test_ode_refuses_other_terrains():
    """A terrain ODE has no ground for is refused in one line naming its type."""
    ode = _ode()
    with pytest.raises(ValueError, match="got _Ripples"):
        ode.OdeEngine(sj.WormSpec(), _Ripples(), 1.0, ode.OdeSetup(), 1)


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


def test_a_shipped_gait_walks_on_bumps_in_ode():
    """Two copies of a shipped wave gait on a bump field (seed 3, on a slope 0.1), the quick
    objective (0.8 s): on ODE's height-field ground they complete the cycle upright, with no
    blow-up, and advance (about 0.4 length units; 0.2 asked)."""
    import pathlib
    import sys

    ode = _ode()
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))
    from common import nudged, objective_config

    saved = sj.resolve_controller(FLAT_GAIT)
    thetas = nudged(saved.params, saved.layout, 1e-4, 2, seed=0)
    out = ode.ode_evaluate(thetas, spec=saved.spec, layout=saved.layout, terrain=make_terrain("bumps", 0.1, seed=3),
                           config=objective_config(quick=True))
    assert not out.blew_up.any() and out.completed.all() and not out.fell.any()
    assert (out.distance > 0.2).all(), out.distance


WITNESS_GAIT = "docs/controllers/slope02_wave_seed1.json"
FLAT_GAIT = "docs/controllers/solid_wave_flat_seed1.json"
