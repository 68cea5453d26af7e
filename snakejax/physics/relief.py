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


def probe_geometry(prm: Params, kin: Kinematics):
    """The probes' geometry: ``(cx, cy, z, hit, h, n, dx, dy)``, each ``(K, nb, *batch)`` (``n``
    three of them): peak position, height of the box's lowest point above it, whether the
    vertical line meets the box at a real peak, ground height and normal at the peak, and the
    peak's horizontal offset from the COM."""
    half = 0.5 * prm.side
    reach = half * math.sqrt(3.0)
    R, p = kin.Rst, kin.pst
    cx, cy, on = prm.terrain.peaks(p[0], p[1], reach)  # (K, nb, *batch)
    e = lambda x: x[None]  # (nb, *batch) -> (1, nb, *batch)  # noqa: E731
    dx, dy = cx - e(p[0]), cy - e(p[1])
    # The line X(t) = (c_x, c_y, t) in the box frame: o + t u, o = Rᵀ (c_x, c_y, 0) − Rᵀ p, u = Rᵀ e_z.
    o = [e(R[0][a]) * dx + e(R[1][a]) * dy - e(R[2][a] * p[2]) for a in range(3)]
    t_in = t_out = None
    for a in range(3):
        u = e(R[2][a])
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


def relief_gap(prm: Params, kin: Kinematics):
    """How far (vertically, ≥ 0) the deepest probe of each candidate is inside the relief:
    ``(*batch)``; the start pose is lifted by it."""
    _, _, z, hit, h, _, _, _ = probe_geometry(prm, kin)
    return jnp.maximum(jnp.max(jnp.where(hit, h - z, 0.0), axis=(0, 1)), 0.0)


def relief_points(prm: Params, kin: Kinematics):
    """Every probe's contact: ``(pos, n, F, d, touching, depth)`` with the world point ``pos`` (3),
    ground normal ``n`` (3), world force ``F`` (3), its offset ``d`` (3) from the segment's COM,
    ``touching`` and penetration ``depth``, each ``(K, nb, *batch)``."""
    R, p = kin.Rst, kin.pst
    e = lambda x: x[None]  # noqa: E731
    cx, cy, z, hit, h, n, dx, dy = probe_geometry(prm, kin)
    depth = (h - z) * n[2]
    touching = hit & (depth > 0)
    d = [dx, dy, z - e(p[2])]  # probe point relative to the COM, world axes
    w = [e(al.dot(R[a], kin.vst[:3])) for a in range(3)]  # world angular velocity
    v = [e(al.dot(R[a], kin.vst[3:])) for a in range(3)]
    wxd = al.cross(w, d)
    vp = [v[a] + wxd[a] for a in range(3)]
    vn = al.dot(vp, n)
    fn = jnp.where(touching, jnp.maximum(prm.k * depth - prm.c * vn, 0.0), 0.0)
    vt = [vp[a] - vn * n[a] for a in range(3)]
    g = -prm.mu * fn / jnp.sqrt(al.dot(vt, vt) + prm.eps * prm.eps)
    F = [fn * n[a] + g * vt[a] for a in range(3)]
    return [cx, cy, z], list(n), F, d, touching, depth


def relief_forces(prm: Params, kin: Kinematics):
    """World forces and moments of every segment's peak probes (module doc).

    Returns ``(F, M, depth)``: the total force on each segment (three ``(nb, *batch)``
    arrays, world axes), its moment about the segment's COM (the same) and each candidate's
    deepest probe penetration ``(*batch)`` (≥ 0).
    """
    _, _, F, d, touching, depth = relief_points(prm, kin)
    M = al.cross(d, F)
    Fsum = [jnp.sum(x, axis=0) for x in F]
    Msum = [jnp.sum(x, axis=0) for x in M]
    deepest = jnp.max(jnp.where(touching, depth, 0.0), axis=(0, 1))
    return Fsum, Msum, deepest
