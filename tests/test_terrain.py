"""Terrains beyond the plane: bump fields and height arrays (height, normals, contact, errors)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax.model.terrain import Bumps, HeightField, Plane, make_terrain

jax.config.update("jax_enable_x64", True)

RNG = np.random.default_rng(0)
XS = jnp.asarray(RNG.uniform(-4.0, 4.0, 64))
YS = jnp.asarray(RNG.uniform(-3.0, 3.0, 64))


def _fd_normal(terrain, x, y, h=1e-6):
    hx = (terrain.height(x + h, y) - terrain.height(x - h, y)) / (2 * h)
    hy = (terrain.height(x, y + h) - terrain.height(x, y - h)) / (2 * h)
    n = jnp.stack([-hx, -hy, jnp.ones_like(hx)])
    return n / jnp.linalg.norm(n, axis=0)


@pytest.mark.parametrize(
    "terrain",
    [
        Bumps(height=0.1, width=0.5, density=0.8, seed=3, slope=0.1),
        Bumps(height=0.3, width=0.2, density=1.0, seed=11),
        HeightField(np.random.default_rng(1).normal(size=(9, 7)) * 0.2, origin=(-4.0, -3.0), spacing=(1.0, 1.0)),
    ],
    ids=["bumps_on_slope", "dense_bumps", "height_field"],
)
def test_normal_is_the_height_gradient(terrain):
    n = jnp.stack([jnp.broadcast_to(c, XS.shape) for c in terrain.normal(XS, YS)])
    np.testing.assert_allclose(n, _fd_normal(terrain, XS, YS), atol=1e-7)
    np.testing.assert_allclose(jnp.linalg.norm(n, axis=0), 1.0, atol=1e-12)
    # Autodiff of the height agrees with the analytic normal too (differentiable in the state).
    gx = jax.vmap(jax.grad(lambda x, y: terrain.height(x, y), argnums=(0, 1)))(XS, YS)
    np.testing.assert_allclose(-gx[0] * n[2], n[0], atol=1e-9)
    np.testing.assert_allclose(-gx[1] * n[2], n[1], atol=1e-9)


def test_bump_field_is_seeded_bounded_and_batched():
    x, y = np.meshgrid(np.linspace(-6, 6, 241), np.linspace(-6, 6, 241))
    a = np.asarray(Bumps(height=0.1, width=0.5, density=0.6, seed=5).height(x, y))
    b = np.asarray(Bumps(height=0.1, width=0.5, density=0.6, seed=5).height(x, y))
    c = np.asarray(Bumps(height=0.1, width=0.5, density=0.6, seed=6).height(x, y))
    np.testing.assert_array_equal(a, b)  # procedural: same seed, same field
    assert np.abs(a - c).max() > 0.05  # another seed, another field
    assert a.min() >= 0.0 and 0.09 < a.max() <= 0.4  # bumps only rise, at most 4 overlap
    assert 0.1 < np.mean(a > 0) < 0.9
    assert np.all(np.asarray(Bumps(height=0.1, density=0.0).height(x, y)) == 0.0)
    # One field per candidate: a seed per lane of a batch-last array.
    fam = Bumps(height=0.1, seed=jnp.arange(3))
    pts = jnp.broadcast_to(jnp.asarray([1.3, 0.2])[:, None, None], (2, 4, 3))
    h = np.asarray(fam.height(pts[0], pts[1]))
    for k in range(3):
        np.testing.assert_array_equal(h[:, k], np.asarray(Bumps(height=0.1, seed=k).height(pts[0][:, k], pts[1][:, k])))
    assert fam.batch_shape == (3,) and Plane(0.0).batch_shape == ()


def test_height_field_interpolates_its_samples():
    z = np.random.default_rng(2).normal(size=(6, 5))
    hf = HeightField(z, origin=(1.0, -2.0), spacing=(0.5, 0.25))
    i, j = np.meshgrid(np.arange(6), np.arange(5), indexing="ij")
    np.testing.assert_allclose(hf.height(1.0 + 0.5 * i, -2.0 + 0.25 * j), z, atol=1e-12)
    # A linear ramp is reproduced exactly between samples (Catmull-Rom is exact on linears).
    ramp = HeightField(0.3 * np.arange(8)[:, None] * np.ones((1, 4)), spacing=(1.0, 1.0))
    np.testing.assert_allclose(ramp.height(jnp.asarray([2.25, 3.7]), jnp.asarray([1.1, 2.0])), [0.675, 1.11], atol=1e-12)


def test_bad_terrain_input_is_named():
    with pytest.raises(ValueError, match="Bumps.height must be >= 0"):
        Bumps(height=-0.1)
    with pytest.raises(ValueError, match="Bumps.width must be > 0"):
        Bumps(width=0.0)
    with pytest.raises(ValueError, match="density must be in"):
        Bumps(density=1.5)
    with pytest.raises(ValueError, match="seed must be an integer"):
        Bumps(seed=1.5)
    with pytest.raises(ValueError, match="2-D array"):
        HeightField(np.zeros(5))
    with pytest.raises(ValueError, match=r"heights\[1, 2\] is not finite"):
        z = np.zeros((3, 4))
        z[1, 2] = np.nan
        HeightField(z)
    with pytest.raises(ValueError, match="spacing"):
        HeightField(np.zeros((3, 3)), spacing=(1.0, -1.0))
    with pytest.raises(ValueError, match="terrain must be one of"):
        make_terrain("ice")
    with pytest.raises(ValueError, match="bump height must be >= 0"):
        make_terrain("bumps", bump_height=-1.0)
    with pytest.raises(ValueError, match="use terrain 'slope'"):
        make_terrain("flat", slope=0.1)


SMALL = sj.WormSpec(n_segments=4, n_muscles=1)


def test_resting_worm_on_bumps_starts_clear_and_does_not_creep():
    terrain = Bumps(height=0.15, width=0.4, density=0.9, seed=jnp.arange(2, dtype=jnp.int32))
    system = sj.make_system(SMALL, terrain=terrain, dtype=jnp.float64)
    s0 = sj.initial_state(system)
    assert s0.batch_shape == (2,)  # one start per field
    from snakejax.physics.kinematics import forward_kinematics, point_positions
    from snakejax.physics.params import Params
    from snakejax.physics.relief import probe_geometry, probe_slots

    prm = Params(system, 1)
    kin = forward_kinematics(system, s0)
    pts = point_positions(prm, kin)
    corners = np.asarray(pts[2] - terrain.height(pts[0], pts[1])).min(axis=(0, 1))
    probes = np.inf
    for di, dj in probe_slots(prm):  # the relief probes' clearance
        _, _, z, hit, h, _, _, _ = probe_geometry(prm, kin, jnp.int32(di), jnp.int32(dj))
        probes = np.minimum(probes, np.asarray(jnp.where(hit, z - h, np.inf)).min(axis=0))
    gap = np.minimum(corners, probes)  # per field: the lowest of every contact point
    assert gap.min() >= -1e-9 and gap.max() < 1e-9  # lifted just clear of the relief
    n = 1500
    # Corners hold by their friction anchors: no creep.  Relief probes have velocity-regularised
    # friction, which creeps where a probe must hold a tangential load (at most ε·slope).
    for relief, creep in ((False, 1e-4), (True, 5e-3)):
        system = sj.make_system(dataclasses.replace(SMALL, relief_contact=relief), terrain=terrain, dtype=jnp.float64)
        tr = sj.simulate(system, sj.initial_state(system), jnp.zeros((n, SMALL.n_joints, 2)), 2e-3, n, stride=500)
        assert not np.any(np.asarray(tr.blew_up))
        pos = np.asarray(tr.states.pos)  # (3 records, 3, 2) at 1, 2, 3 s
        assert np.abs(pos[2] - pos[1]).max() < creep  # settled on the bumps
        assert np.asarray(tr.max_depth).max() < 0.02


def test_gradient_through_bump_contact_matches_finite_differences():
    terrain = Bumps(height=0.12, width=0.35, density=1.0, seed=4)
    system = sj.make_system(SMALL, terrain=terrain, dtype=jnp.float64)
    s0 = sj.initial_state(system)
    n = 150
    base = jnp.asarray(np.sin(np.linspace(0, 6, n))[:, None] * np.array([[4.0, -3.0, 2.0]]))

    def advance(a):
        tr = sj.simulate(system, s0, a * base, 2e-3, n)
        return tr.final.pos[0] + 0.3 * tr.final.pos[1]

    vg = jax.jit(jax.value_and_grad(advance))  # one program for the gradient and the differences
    g = vg(1.0)[1]
    h = 1e-6
    fd = (vg(1.0 + h)[0] - vg(1.0 - h)[0]) / (2 * h)
    assert abs(float(g)) > 1e-4
    np.testing.assert_allclose(float(g), float(fd), rtol=1e-4, atol=1e-8)


def test_one_plane_per_candidate_starts_each_worm_on_its_own_slope():
    import equinox as eqx

    slopes = jnp.asarray([0.0, 0.1, 0.25])
    family = eqx.tree_at(lambda t: t.slope, Plane(0.0), slopes)
    assert family.batch_shape == (3,)
    s0 = sj.initial_state(sj.make_system(SMALL, terrain=family, dtype=jnp.float64))
    assert s0.batch_shape == (3,)
    for k, s in enumerate(np.asarray(slopes)):
        one = sj.initial_state(sj.make_system(SMALL, terrain=Plane(float(s)), dtype=jnp.float64))
        for name in ("pos", "quat", "anchor"):
            np.testing.assert_allclose(np.asarray(getattr(s0, name))[..., k], np.asarray(getattr(one, name)), atol=1e-12)
