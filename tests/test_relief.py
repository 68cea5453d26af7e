"""Relief contact: bumps under the faces and edges of a segment are felt (snakejax.physics.relief)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gradcheck import assert_matches_central_differences

import snakejax as sj
from snakejax.kernel import build
from snakejax.model.system import make_system
from snakejax.model.terrain import Bumps, Terrain
from snakejax.physics.kinematics import forward_kinematics, initial_state
from snakejax.physics.simulate import simulate

DT = 5e-4


class Studs(Terrain):
    """Flat ground z = 0 with narrow bumps ``a (1 − r²/w²)³`` at given centres (its peaks)."""

    centres: tuple = ((0.0, 0.0),)
    a: float = 0.1
    w: float = 0.1

    def _h(self, x, y):
        x, y = jnp.asarray(x), jnp.asarray(y)
        h = hx = hy = jnp.zeros_like(x)
        for cx, cy in self.centres:
            dx, dy = x - cx, y - cy
            s = (dx * dx + dy * dy) / self.w**2
            one = jnp.where(s < 1, 1 - s, 0.0)
            h = h + self.a * one**3
            hx = hx - 6 * self.a * one**2 * dx / self.w**2
            hy = hy - 6 * self.a * one**2 * dy / self.w**2
        return h, hx, hy

    def height(self, x, y):
        return self._h(x, y)[0]

    def normal(self, x, y):
        _, hx, hy = self._h(x, y)
        inv = 1 / jnp.sqrt(1 + hx * hx + hy * hy)
        return -hx * inv, -hy * inv, inv

    def base_normal(self, x, y):
        return 0.0, 0.0, 1.0

    def base_height(self, x, y):
        return jnp.zeros_like(jnp.asarray(x))

    has_peaks = True

    def peak_window(self, reach):
        return (0, len(self.centres) // 2)  # 2·(n // 2) + 1 ≥ n slots, the centres in order

    def peak(self, x, y, reach, di, dj):
        x = jnp.asarray(x)
        k = dj + len(self.centres) // 2
        c = jnp.asarray(self.centres + ((0.0, 0.0),), x.dtype)[jnp.clip(k, 0, len(self.centres))]
        cx, cy = jnp.full_like(x, c[0]), jnp.full_like(x, c[1])
        on = ((cx - x) ** 2 + (cy - jnp.asarray(y)) ** 2 <= reach * reach) & (k < len(self.centres))
        return cx, cy, on


def _settle(spec, terrain, steps=3000, **start):
    system = make_system(spec, terrain=terrain, dtype=jnp.float64)
    s0 = initial_state(system, **start)
    tr = simulate(system, s0, lambda t: jnp.zeros(spec.n_joints), DT, steps)
    assert not bool(tr.blew_up)
    return system, tr


def _studs_under_faces(spec, a=0.1, w=0.1, off=0.25):
    """Four studs under the bottom face of each segment of the straight worm lying at x = 0,
    a quarter side from the face centre: no corner is over any of them."""
    xs = np.arange(spec.n_segments) * spec.side  # the straight worm's segment centres
    return Studs(centres=tuple((float(x + sx * off), sy * off) for x in xs for sx in (-1, 1) for sy in (-1, 1)),
                 a=a, w=w)


def test_studs_under_the_middle_of_faces_hold_the_worm_up_at_the_analytic_height():
    """Each cube rests on its four studs: each carries m g / 4, so it sinks d = m g / (4 k) into
    them and the COM sits at a + side/2 − d; without relief contact the studs pass through the
    faces and the cubes lie on the ground (COM at side/2 − m g / (4 k), on the corners)."""
    spec = sj.WormSpec(n_segments=3, n_muscles=1, muscle_map=((1.0,), (1.0,)))
    terrain = _studs_under_faces(spec)
    k, g = float(sj.ContactParams().stiffness), 9.81
    d = spec.mass * g / (4 * k)
    for relief, want in ((True, 0.1 + 0.5 - d), (False, 0.5 - d)):
        system, tr = _settle(sj.WormSpec(**{**spec.__dict__, "relief_contact": relief}), terrain, clearance=0.12)
        z = np.asarray(forward_kinematics(system, tr.final).pst[2])
        np.testing.assert_allclose(z, want, atol=2e-5)


def test_a_stud_under_an_edge_is_felt_on_that_edge():
    """A stud just inside the middle of a bottom edge (0.05 from it, half a side from both
    corners) lifts that edge: the worm rolls (rigidly: its hinges only pitch) by a sizeable
    fraction of atan(a / side) and the segment rides up; without relief contact it lies flat,
    the stud inside it."""
    spec = sj.WormSpec(n_segments=3, n_muscles=1, muscle_map=((1.0,), (1.0,)), relief_contact=True)
    terrain = Studs(centres=((1.0, -0.45),), a=0.1, w=0.1)  # by the middle segment's y = −½ edge
    system, tr = _settle(spec, terrain)
    kin = forward_kinematics(system, tr.final)
    R = np.asarray([[kin.Rst[a][b][1] for b in range(3)] for a in range(3)])
    roll = np.arctan2(R[2, 1], R[2, 2])  # about +x: the −y edge up means a positive roll
    assert 0.3 * np.arctan(0.1) < abs(roll) < 1.5 * np.arctan(0.1), roll
    assert float(kin.pst[2][1]) > 0.52
    off = sj.WormSpec(**{**spec.__dict__, "relief_contact": False})
    system, tr = _settle(off, terrain)
    kin = forward_kinematics(system, tr.final)
    R = np.asarray([[kin.Rst[a][b][1] for b in range(3)] for a in range(3)])
    assert abs(np.arctan2(R[2, 1], R[2, 2])) < 1e-3


@pytest.mark.parametrize("terrain", [sj.Plane(0.1), Bumps(height=0.05, density=0.0, seed=3)], ids=["slope", "no-bumps"])
def test_relief_adds_nothing_where_there_is_no_relief(terrain):
    """On a plane, and on a bump field without bumps, a driven worm's rollout is bit for bit the
    same with relief contact on and off."""
    out = []
    for relief in (True, False):
        spec = sj.WormSpec(n_segments=4, n_muscles=3, relief_contact=relief)
        system = make_system(spec, terrain=terrain, dtype=jnp.float32)
        s0 = initial_state(system)
        tau = lambda t: 30.0 * jnp.sin(2 * jnp.pi * t + jnp.arange(3, dtype=jnp.float32))  # noqa: E731
        out.append(simulate(system, s0, tau, DT, 600).final)
    for a, b in zip(np.asarray(out[0].pos), np.asarray(out[1].pos), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.asarray(out[0].q), np.asarray(out[1].q))


def test_bumps_peaks_are_the_bump_centres_the_field_is_made_of():
    """Every local maximum of a bump field within reach of a point lies at one of the peaks
    the field names there, and every peak named is a real bump (at least H/2 high)."""
    t = Bumps(height=0.05, width=0.5, density=0.7, seed=11)
    x0, y0, reach = 3.3, -1.2, 0.9
    cx, cy, on = (np.asarray(v)[:, 0] for v in t.peaks(jnp.asarray([x0]), jnp.asarray([y0]), reach))
    cx, cy = cx[on], cy[on]
    assert len(cx) >= 2
    assert (np.asarray(t.height(cx, cy)) >= 0.025 - 1e-7).all()
    g = np.linspace(-reach, reach, 181)
    X, Y = np.meshgrid(x0 + g, y0 + g, indexing="ij")
    H = np.asarray(t.height(jnp.asarray(X), jnp.asarray(Y)))
    inner = H[1:-1, 1:-1]
    peak = (inner > 0.01) & np.all([inner > H[1 + di:H.shape[0] - 1 + di, 1 + dj:H.shape[1] - 1 + dj]
                                    for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj], axis=0)
    inside = (X[1:-1, 1:-1] - x0) ** 2 + (Y[1:-1, 1:-1] - y0) ** 2 < (reach - 0.1) ** 2
    found = np.argwhere(peak & inside)
    assert len(found) >= 1
    for i, j in found:
        px, py = X[1 + i, 1 + j], Y[1 + i, 1 + j]
        assert np.min(np.hypot(cx - px, cy - py)) < 0.03, (px, py)


def _short_objective():
    import pathlib
    import sys

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))
    from engine_ab import short_objective

    return short_objective()


# A 4-segment worm on bumps one per cell of a side's width: 9 probes per segment (small kernels).
RELIEF_SPEC, RELIEF_LAYOUT = sj.WormSpec(n_segments=4, n_muscles=3), sj.ControllerLayout(n_muscles=3)
RELIEF_BUMPS, RELIEF_STEPS = Bumps(height=0.1, width=0.5, density=0.8, seed=5), 300
needs_kernel = pytest.mark.skipif(not build.enabled() or build.compiler() is None,
                                  reason="kernel disabled or no C++ compiler")


@needs_kernel
def test_fused_kernel_feels_the_relief_as_the_jax_engine_does():
    """On a bump field the fused kernel (the same relief function, lowered) gives the JAX
    engine's outcomes to 1e-9 in float64 (the studs tests above show the relief changes them)."""
    from snakejax.engine import evaluate as ev

    theta = np.asarray(RELIEF_LAYOUT.sample(jax.random.PRNGKey(2), (4,)), np.float64)
    ground = dict(terrain=RELIEF_BUMPS, n_steps=RELIEF_STEPS, dtype="float64", config=_short_objective())
    ref = ev.evaluate(theta, spec=RELIEF_SPEC, layout=RELIEF_LAYOUT, engine="jax", **ground)
    ker = ev.evaluate(theta, spec=RELIEF_SPEC, layout=RELIEF_LAYOUT, engine="kernel", **ground)
    assert not np.asarray(ref.blew_up).any()
    for name in ("distance", "lateral_drift", "max_roll", "heading_error"):
        np.testing.assert_allclose(np.asarray(getattr(ker, name)), np.asarray(getattr(ref, name)), rtol=0, atol=1e-9)


@needs_kernel
def test_gradient_kernel_through_the_relief_loop_matches_finite_differences():
    """The probes are one loop over slots, rematerialised in reverse mode: the fused
    value-and-gradient kernel on a bump field agrees with central differences of its value
    (float64) wherever the rollout is smooth in ±h."""
    from snakejax.engine.gradients import kernel_objective

    # One smooth march-and-pause cycle of 0.15 s (300 steps): a differentiable surrogate.
    cfg = sj.ObjectiveConfig(gait=sj.GaitConfig(march_time=0.1, max_pause=0.05, pause="pd", switching="smooth",
                                                blend_time=0.02), n_cycles=1)
    spec = sj.WormSpec(n_segments=3, n_muscles=1, muscle_map=((1.0,), (1.0,)))  # the smallest worm: short builds
    layout = sj.ControllerLayout(n_muscles=1)
    theta = np.asarray(layout.sample(jax.random.PRNGKey(4), (8,)), np.float64)
    fobj = kernel_objective(spec=spec, layout=layout, config=cfg, dtype="float64", terrain=RELIEF_BUMPS, dt=DT)
    value, grad = (np.asarray(v) for v in fobj.value_and_grad(theta))
    np.testing.assert_array_equal(value, np.asarray(fobj(theta)))
    assert np.abs(grad).max() > 0
    assert_matches_central_differences(fobj, theta, grad, range(layout.n_params), min_checked=16)


def test_a_height_field_peak_under_a_face_is_felt_and_a_flat_field_adds_nothing():
    """A user height array: one raised sample under the middle of a segment's bottom face is a
    peak (a strict local maximum of the grid) that lifts the segment with relief contact; a flat
    array has no peaks, so relief on and off give the same rollout bit for bit."""
    from snakejax.model.terrain import HeightField

    spec = sj.WormSpec(n_segments=3, n_muscles=1, muscle_map=((1.0,), (1.0,)))
    grid = np.zeros((41, 41))
    grid[20, 10] = 0.1  # at (1, 0): the middle segment's face centre, origin (-1, -1), spacing 0.1
    field = HeightField(grid, origin=(-1.0, -1.0), spacing=(0.1, 0.1))
    assert float(field.peak_mask.sum()) == 1.0
    z = {}
    for relief in (True, False):
        system, tr = _settle(sj.WormSpec(**{**spec.__dict__, "relief_contact": relief}), field, steps=2000)
        z[relief] = np.asarray(forward_kinematics(system, tr.final).pst[2])
    assert z[True][1] > z[False][1] + 0.03  # held up by the peak (a bicubic bump 0.1 high, 0.2 wide)
    flat = HeightField(np.zeros((41, 41)), origin=(-1.0, -1.0), spacing=(0.1, 0.1))
    assert float(flat.peak_mask.sum()) == 0.0
    finals = [_settle(sj.WormSpec(**{**spec.__dict__, "relief_contact": r}), flat, steps=300)[1].final for r in (True, False)]
    np.testing.assert_array_equal(np.asarray(finals[0].pos), np.asarray(finals[1].pos))
