"""Relief contact: the terrain's peaks felt by every face and edge of a segment.

Against a plane the deepest points of a box are always among its eight corners, which is
what the ground contact samples (:mod:`snakejax.physics.contact`).  Against relief they are
not: a bump under the middle of a face, or under an edge between two corners, would pass
through the box.  So a terrain with relief names its **peaks** near each segment
(:meth:`snakejax.model.terrain.Terrain.peaks`: for :class:`~snakejax.model.terrain.Bumps`
the centre of every bump within the segment's reach, ``(2r + 1)²`` cells of the bump
lattice), and each peak is a contact probe:

* the vertical line through the peak ``(c_x, c_y)`` meets the box (slab test in the box
  frame) first at height ``z``, the lowest point of the box above the peak, on whichever face
  or edge lies there;
* its penetration is ``d = (h(c) − z) n_z``, the same first-order signed distance the corners
  use (exact where the box's lower surface is level: a bump's peak is then the deepest point
  of the bump inside the face);
* while ``d > 0`` the probe carries the ground's normal law ``f_n = max(0, k d − c v_n)`` and
  velocity-regularised Coulomb friction ``f_t = −μ f_n v_t / sqrt(|v_t|² + ε²)`` (the point
  slides over the box surface as the box moves, so it has no lasting identity for a friction
  anchor), applied at the probe point.

A terrain without peaks (a plane: :meth:`~snakejax.model.terrain.Terrain.peaks` returns
``None``) adds nothing, so on flat ground the rollout is bit for bit the corners' alone; a
lattice cell without a bump gives a probe that never touches.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from . import algebra as al
from .params import Params

if TYPE_CHECKING:
    from .kinematics import Kinematics

_PARALLEL = 1e-9  # |direction component| below which the vertical line is parallel to a slab
_FAR = 1e6  # a slab parameter standing for ±∞ (length units; far beyond any reach)


def has_relief(prm: Params) -> bool:
    """Whether the system's terrain has peaks and the body feels them
    (:attr:`snakejax.model.spec.WormSpec.relief_contact`)."""
    return bool(prm.system.spec.relief_contact) and prm.slope is None and prm.terrain.has_peaks


def probe_slots(prm: Params) -> list[tuple[int, int]]:
    """The ``K`` probe slots ``(di, dj)`` of every segment (static): the window of lattice cells
    around the segment's centre that holds every peak within its reach (half the space diagonal)."""
    rx, ry = prm.terrain.peak_window(_reach(prm))
    return [(di, dj) for di in range(-rx, rx + 1) for dj in range(-ry, ry + 1)]


def _reach(prm: Params) -> float:
    return 0.5 * prm.side * math.sqrt(3.0)


def probe_geometry(prm: Params, kin: Kinematics, di, dj):
    """One probe slot's geometry on every segment: ``(cx, cy, z, hit, h, n, dx, dy)``, each
    ``(nb, *batch)`` (``n`` three of them): peak position, height of the box's lowest point above
    it, whether the vertical line meets the box at a real peak, ground height and normal at the
    peak, and the peak's horizontal offset from the COM.  ``(di, dj)`` is the slot (integer
    scalars, may be traced; :func:`probe_slots`)."""
    half = 0.5 * prm.side
    reach = _reach(prm)
    R, p = kin.Rst, kin.pst
    cx, cy, on = prm.terrain.peak(p[0], p[1], reach, di, dj)  # (nb, *batch)
    dx, dy = cx - p[0], cy - p[1]
    # The line X(t) = (c_x, c_y, t) in the box frame: o + t u, o = Rᵀ (c_x, c_y, 0) − Rᵀ p, u = Rᵀ e_z.
    o = [R[0][a] * dx + R[1][a] * dy - R[2][a] * p[2] for a in range(3)]
    t_in = t_out = None
    for a in range(3):
        u = R[2][a]
        parallel = jnp.abs(u) <= _PARALLEL
        inv = 1.0 / jnp.where(parallel, 1.0, u)
        t1, t2 = (-half - o[a]) * inv, (half - o[a]) * inv
        inside = jnp.abs(o[a]) <= half
        lo = jnp.where(parallel, jnp.where(inside, -_FAR, _FAR), jnp.minimum(t1, t2))
        hi = jnp.where(parallel, jnp.where(inside, _FAR, -_FAR), jnp.maximum(t1, t2))
        t_in = lo if t_in is None else jnp.maximum(t_in, lo)
        t_out = hi if t_out is None else jnp.minimum(t_out, hi)
    hit = on & (t_in <= t_out)
    z = jnp.where(hit, t_in, 0.0)
    h, n = prm.ground(cx, cy)
    return cx, cy, z, hit, h, n, dx, dy


def _over_slots(prm: Params, step, init):
    """Fold ``carry = step(carry, di, dj)`` over the probe slots in a ``lax.scan`` (one loop in
    the fused kernel, not ``K`` copies of the probe), the slot's offsets carried along."""
    slots = probe_slots(prm)
    r0, c0 = slots[0]

    def body(carry, _):
        acc, di, dj = carry
        acc = step(acc, di, dj)
        wrap = dj + 1 > -c0
        return (acc, jnp.where(wrap, di + 1, di), jnp.where(wrap, jnp.int32(c0), dj + 1)), None

    (acc, _, _), _ = jax.lax.scan(body, (init, jnp.int32(r0), jnp.int32(c0)), None, length=len(slots))
    return acc


def relief_gap(prm: Params, kin: Kinematics):
    """How far (vertically, ≥ 0) the deepest probe of each candidate is inside the relief:
    ``(*batch)``; the start pose is lifted by it."""
    def step(gap, di, dj):
        _, _, z, hit, h, _, _, _ = probe_geometry(prm, kin, di, dj)
        return jnp.maximum(gap, jnp.max(jnp.where(hit, h - z, 0.0), axis=0))

    return _over_slots(prm, step, jnp.zeros_like(kin.pst[2][0]))


def probe_contact(prm: Params, kin: Kinematics, di, dj):
    """One probe slot's contact on every segment: ``(pos, n, F, d, touching, depth)`` with the
    world point ``pos`` (3), ground normal ``n`` (3), world force ``F`` (3), its offset ``d`` (3)
    from the segment's COM, ``touching`` and penetration ``depth``, each ``(nb, *batch)``."""
    R, p = kin.Rst, kin.pst
    cx, cy, z, hit, h, n, dx, dy = probe_geometry(prm, kin, di, dj)
    depth = (h - z) * n[2]
    touching = hit & (depth > 0)
    d = [dx, dy, z - p[2]]  # probe point relative to the COM, world axes
    w = [al.dot(R[a], kin.vst[:3]) for a in range(3)]  # world angular velocity
    v = [al.dot(R[a], kin.vst[3:]) for a in range(3)]
    wxd = al.cross(w, d)
    vp = [v[a] + wxd[a] for a in range(3)]
    vn = al.dot(vp, n)
    fn = jnp.where(touching, jnp.maximum(prm.k * depth - prm.c * vn, 0.0), 0.0)
    vt = [vp[a] - vn * n[a] for a in range(3)]
    g = -prm.mu * fn / jnp.sqrt(al.dot(vt, vt) + prm.eps * prm.eps)
    F = [fn * n[a] + g * vt[a] for a in range(3)]
    return [cx, cy, z], list(n), F, d, touching, depth


def relief_points(prm: Params, kin: Kinematics):
    """Every probe's contact (:func:`probe_contact`), slots stacked first: each ``(K, nb, *batch)``
    (for drawing; the dynamics fold the slots in :func:`relief_forces`)."""
    slots = [probe_contact(prm, kin, jnp.int32(di), jnp.int32(dj)) for di, dj in probe_slots(prm)]
    shape = jnp.shape(slots[0][4])

    def stack(get):
        return jnp.stack([jnp.broadcast_to(jnp.asarray(get(s)), shape) for s in slots])

    pos, n, F, d = ([stack(lambda s, i=i, a=a: s[i][a]) for a in range(3)] for i in range(4))
    return pos, n, F, d, stack(lambda s: s[4]), stack(lambda s: s[5])


def relief_forces(prm: Params, kin: Kinematics):
    """World forces and moments of every segment's peak probes (module doc).

    Returns ``(F, M, depth)``: the total force on each segment (three ``(nb, *batch)``
    arrays, world axes), its moment about the segment's COM (the same) and each candidate's
    deepest probe penetration ``(*batch)`` (≥ 0).  The slots are summed in one loop
    (:func:`_over_slots`), rematerialised for reverse mode, so a gradient stores nothing per slot.
    """
    def step(acc, di, dj):
        Fs, Ms, deepest = acc
        _, _, F, d, touching, depth = probe_contact(prm, kin, di, dj)
        M = al.cross(d, F)
        return ([Fs[a] + F[a] for a in range(3)], [Ms[a] + M[a] for a in range(3)],
                jnp.maximum(deepest, jnp.max(jnp.where(touching, depth, 0.0), axis=0)))

    like = jnp.zeros_like(kin.pst[0])
    fold = jax.checkpoint(lambda: _over_slots(prm, step, ([like] * 3, [like] * 3, jnp.zeros_like(like[0]))))
    return fold()
