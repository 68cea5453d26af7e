"""Self-collision: oriented box–box contact between every pair of non-adjacent segments.

Geometry (per pair A, B of cubes with half side ``h``; ``C = R_Aᵀ R_B``, ``t = R_Aᵀ (p_B − p_A)``):

* **Separating axes.**  The 15 candidate axes of two boxes are A's three face normals, B's
  three and the nine cross products ``A_i × B_j``.  Along a unit axis L the boxes overlap by
  ``r_A(L) + r_B(L) − |t·L|`` with ``r(L) = h Σ_k |L·axis_k|``; cross axes are normalised by
  ``|A_i × B_j| = sqrt(C_{i+1,j}² + C_{i+2,j}²)`` and skipped when the edges are parallel
  (``|A_i × B_j|² < 1e-6``).  The boxes are separated iff some overlap is ≤ 0; otherwise the
  smallest overlap δ is the exact penetration depth (the minimum translation that separates
  two convex polyhedra lies along one of these axes) and its axis, oriented from A to B, is
  the contact normal n.
* **Contact points.**  A face axis makes its box the *reference* and the other the
  *incident* box; the incident box's face most anti-parallel to the reference normal
  ``m`` (``m = ±n``, pointing from reference to incident) gives four vertices, each with depth
  ``d_v = h − (v − p_ref)·m`` below the reference face, placed at the vertex clamped into
  the reference box (a vertex beyond the reference face's rim is moved onto the rim: the
  corners of the clipped polygon when the faces are aligned) and shifted half its depth
  towards the reference face.  The deepest of them is exactly δ.  An edge axis gives one point,
  midway between the closest points of the two edges (each clamped to its edge), with
  depth δ.

Force law (per point, :class:`snakejax.model.system.SelfContact`): with ``v_rel`` the
velocity of B's material point relative to A's, ``v_n = v_rel·n``,

    f_n = max(0, k d − c v_n)   (d > 0),     f_t = −μ f_n v_t / sqrt(|v_t|² + ε²),

a penalty normal spring-damper like the ground's and a regularised Coulomb friction (box–box
points have no lasting identity, so there is no friction anchor).  B receives ``F = f_n n + f_t``
at the point, A receives ``−F``.  Adjacent (hinged) segments never collide.

All arithmetic is elementwise over a leading pair axis and the batch; the fused kernel
(:data:`snakejax.physics.algebra.POINT_BRANCHES`) runs each pair under a ``lax.cond`` on a
bounding-sphere test (centres closer than ``√3`` sides), so lane groups whose pair is far
apart skip it; a far pair's force is exactly zero either way.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import algebra as al

PARALLEL = 1e-6
"""Squared length of ``A_i × B_j`` below which an edge–edge axis is skipped (parallel edges)."""
BIG = 1e30


def pair_offsets(nb: int) -> tuple[int, ...]:
    """Index offsets ``j − i`` of the colliding pairs (i, j): every pair at least two apart."""
    return tuple(range(2, nb))


def pairs(nb: int) -> list[tuple[int, int]]:
    """The non-adjacent segment pairs ``(i, j)``, ``i < j``, in the engine's pair order."""
    return [(i, i + k) for k in pair_offsets(nb) for i in range(nb - k)]


def split_pairs(x, nb: int):
    """Per-body values ``x`` (nb, *batch) as the pairs' A and B values, two (n_pairs, *batch)
    arrays in :func:`pairs` order (static slices, no gather)."""
    offs = pair_offsets(nb)
    return jnp.concatenate([x[: nb - k] for k in offs]), jnp.concatenate([x[k:] for k in offs])


def _sgn(x):
    return jnp.where(x >= 0, 1.0, -1.0).astype(jnp.result_type(x))


def _roll(x, k: int, axis: int):
    """``x`` with index ``i`` along ``axis`` holding ``x[(i + k) % n]`` (static slices)."""
    n = x.shape[axis]
    k %= n
    if k == 0:
        return x
    lo = jax.lax.slice_in_dim(x, k, n, axis=axis)
    hi = jax.lax.slice_in_dim(x, 0, k, axis=axis)
    return jnp.concatenate([lo, hi], axis=axis)


def _sum0(x):
    """Sum over the leading axis as a fixed-order elementwise tree."""
    return al.lead_reduce(jnp.add, x, (0,))


def _axes(R):
    """A rotation (3×3 nested list, columns = box axes) as one (3 axes, 3 components, *S) array."""
    like = jnp.result_type(*[x for row in R for x in row])
    shape = jnp.broadcast_shapes(*[jnp.shape(x) for row in R for x in row])
    return jnp.stack([jnp.stack([jnp.broadcast_to(jnp.asarray(R[a][i], like), shape) for a in range(3)])
                      for i in range(3)])


def pair_contact(h: float, sc, A, B):
    """Contact of one (batch of) box pair(s).

    Args:
        h: half side (length units).  sc: ``(k, c, mu, eps)`` of the self-contact law.
        A, B: ``(R, p, w, v)`` of each box: rotation (3×3 nested list, columns are the box
            axes in world), centre (3), world angular and linear velocity (3 each); every
            entry an array of one shape S (pairs and batch).

    Returns:
        ``(F, M_A, M_B, depth)``: total world force on B (3; A gets −F), the moments about
        A's and B's centres (3 each, world), and the penetration depth δ (S, ≥ 0).
    """
    sat = separation(h, A, B)
    return (*contact(h, sc, A, B, sat), sat[0])


def separation(h: float, A, B):
    """The separating-axis test of :func:`pair_contact`: ``(depth, n, is_edge, on_b, eA, eB, XA,
    XB)``, the penetration depth δ (S, ≥ 0; 0 when separated), the unit normal from A to B (3),
    whether an edge–edge axis won, whether one of B's faces won, the winning edges' directions
    (3 each, meaningful when ``is_edge``), and each box's axes as one (axis, component, *S)
    array."""
    RA, pA = A[0], A[1]
    RB, pB = B[0], B[1]
    XA, XB = _axes(RA), _axes(RB)  # (axis, component, *S)
    f = XA.dtype
    d = jnp.stack([jnp.broadcast_to(jnp.asarray(x, f), XA.shape[2:]) for x in al.vsub(pB, pA)])  # (3, *S)
    C = _sum0(jnp.moveaxis(XA[:, None] * XB[None, :], 2, 0))  # C[i, j] = A_i · B_j
    aC = jnp.abs(C)
    t = _sum0(jnp.moveaxis(XA * d[None], 1, 0))  # (3, *S): B's centre along A's axes
    u = _sum0(jnp.moveaxis(XB * d[None], 1, 0))  # along B's axes
    # Separating axes: A's faces, B's faces, then the nine edge pairs (i, j), row-major.
    ov_a = h + h * _sum0(jnp.moveaxis(aC, 1, 0)) - jnp.abs(t)
    ov_b = h + h * _sum0(aC) - jnp.abs(u)
    n_a = _sgn(t)[:, None] * XA
    n_b = _sgn(u)[:, None] * XB
    C1, C2 = _roll(C, 1, 0), _roll(C, 2, 0)  # C[i+1, j], C[i+2, j]
    n2 = C1 * C1 + C2 * C2  # |A_i × B_j|²
    tl = _roll(t, 2, 0)[:, None] * C1 - _roll(t, 1, 0)[:, None] * C2  # d · (A_i × B_j)
    r = h * (jnp.abs(C1) + jnp.abs(C2) + jnp.abs(_roll(C, 1, 1)) + jnp.abs(_roll(C, 2, 1)))
    valid = n2 > PARALLEL
    inv = jax.lax.rsqrt(jnp.maximum(n2, PARALLEL))
    ov_e = jnp.where(valid, (r - jnp.abs(tl)) * inv, BIG)
    L = al.cross([XA[:, None, a] for a in range(3)], [XB[None, :, a] for a in range(3)])  # (i, j, *S) each
    se = _sgn(tl) * inv
    S = XA.shape[2:]
    n_e = jnp.stack([se * L[a] for a in range(3)], axis=2).reshape((9, 3) + S)
    ov = jnp.concatenate([ov_a, ov_b, ov_e.reshape((9,) + S)])  # (15, *S)
    normals = jnp.concatenate([n_a, n_b, n_e])  # (15, 3, *S)
    # The smallest overlap; ties go to the earlier axis (faces before edges).
    rank = (jnp.arange(15, dtype=f) * (2e-6 * h)).reshape((15,) + (1,) * len(S))
    key = ov + rank
    pick = key == al.lead_reduce(jnp.minimum, key, (0,))[None]  # one-hot (15, *S)
    best = al.lead_reduce(jnp.minimum, ov, (0,))
    n = [_sum0(jnp.where(pick, normals[:, a], 0.0)) for a in range(3)]
    is_edge = al.lead_reduce(jnp.logical_or, pick[6:], (0,))
    on_b = al.lead_reduce(jnp.logical_or, pick[3:6], (0,))
    pick_e = pick[6:].reshape((3, 3) + S)
    eA = [_sum0(_sum0(jnp.where(pick_e, XA[:, None, a], 0.0))) for a in range(3)]
    eB = [_sum0(_sum0(jnp.where(pick_e, XB[None, :, a], 0.0))) for a in range(3)]
    return jnp.maximum(best, 0.0), n, is_edge, on_b, eA, eB, XA, XB


def contact(h: float, sc, A, B, sat):
    """Contact points and forces of :func:`pair_contact` given its :func:`separation`:
    ``(F, M_A, M_B)``."""
    _, pA, wA, vA = A
    _, pB, wB, vB = B
    kk, cc, mu, eps = sc
    depth, n, is_edge, on_b, eA, eB, XA, XB = sat
    f = XA.dtype
    S = XA.shape[2:]
    touching = depth > 0

    # Edge–edge: the edge of each box nearest the other (its corner towards the other box,
    # freed along the edge direction), closest points clamped to the edges.
    colA = [[XA[i, a] for a in range(3)] for i in range(3)]
    colB = [[XB[i, a] for a in range(3)] for i in range(3)]
    sA = [_sgn(al.dot(n, colA[k])) for k in range(3)]
    sB = [_sgn(al.dot(n, colB[k])) for k in range(3)]
    cornerA = al.vadd(pA, [h * al.total(sA[k] * colA[k][a] for k in range(3)) for a in range(3)])
    cornerB = al.vsub(pB, [h * al.total(sB[k] * colB[k][a] for k in range(3)) for a in range(3)])
    PA = al.vsub(cornerA, al.scale(eA, al.dot(al.vsub(cornerA, pA), eA)))
    PB = al.vsub(cornerB, al.scale(eB, al.dot(al.vsub(cornerB, pB), eB)))
    rr = al.vsub(PB, PA)
    cab = al.dot(eA, eB)
    den = jnp.maximum(1.0 - cab * cab, PARALLEL)
    ra, rb = al.dot(rr, eA), al.dot(rr, eB)
    ta = jnp.clip((ra - cab * rb) / den, -h, h)
    tb = jnp.clip((cab * ra - rb) / den, -h, h)
    pe = [0.5 * (PA[a] + ta * eA[a] + PB[a] + tb * eB[a]) for a in range(3)]
    # Face: reference box (A unless one of B's faces won), incident box, normal m from
    # reference to incident; the incident face's four vertices on a leading axis of 4.
    Xref = jnp.where(on_b, XB, XA)
    Xinc = jnp.where(on_b, XA, XB)
    pref = [jnp.where(on_b, pB[a], pA[a]) for a in range(3)]
    pinc = [jnp.where(on_b, pA[a], pB[a]) for a in range(3)]
    m = [jnp.where(on_b, -n[a], n[a]) for a in range(3)]
    am = _sum0(jnp.stack([Xinc[:, a] * m[a] for a in range(3)]))  # (3, *S): m along the incident axes
    ab = jnp.abs(am)
    dom0 = (ab[0] >= ab[1]) & (ab[0] >= ab[2])
    dom1 = ~dom0 & (ab[1] >= ab[2])
    dom = [dom0, dom1, ~dom0 & ~dom1]
    sig = jnp.asarray([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]], f).reshape((4, 2) + (1,) * len(S))
    coef = [jnp.where(dom[k], -_sgn(am[k]), jnp.where(dom[(k - 1) % 3], sig[:, 0], sig[:, 1])) for k in range(3)]
    v = [pinc[a] + h * al.total(coef[k] * Xinc[k, a] for k in range(3)) for a in range(3)]  # (4, *S)
    rel = al.vsub(v, pref)
    dv = h - al.dot(rel, m)
    w = [jnp.clip(al.dot(rel, [Xref[k, a] for a in range(3)]), -h, h) for k in range(3)]
    pf = [pref[a] + al.total(w[k] * Xref[k, a] for k in range(3)) + 0.5 * dv * m[a] for a in range(3)]
    # All five points on one leading axis: the edge point, then the four face points.
    pts = [jnp.concatenate([jnp.broadcast_to(pe[a], S)[None], jnp.broadcast_to(pf[a], (4,) + S)]) for a in range(3)]
    dps = jnp.concatenate([depth[None], dv])
    active = jnp.concatenate([(touching & is_edge)[None], (touching & ~is_edge)[None] & (dv > 0)])
    va = al.vadd(vA, al.cross(wA, al.vsub(pts, pA)))
    vb = al.vadd(vB, al.cross(wB, al.vsub(pts, pB)))
    vr = al.vsub(vb, va)
    vn = al.dot(vr, n)
    fn = jnp.where(active, jnp.maximum(kk * dps - cc * vn, 0.0), 0.0)
    vt = [vr[a] - vn * n[a] for a in range(3)]
    g = -mu * fn * jax.lax.rsqrt(al.dot(vt, vt) + eps * eps)
    Fp = [fn * n[a] + g * vt[a] for a in range(3)]  # (5, *S) each: force on B at each point
    F = [_sum0(x) for x in Fp]
    MA = [-_sum0(x) for x in al.cross(al.vsub(pts, pA), Fp)]
    MB = [_sum0(x) for x in al.cross(al.vsub(pts, pB), Fp)]
    return F, MA, MB


def self_contact_forces(prm, kin):
    """World forces and moments about each COM from self-contact, and the deepest pair overlap.

    Returns ``(F, M, depth)``: ``F``, ``M`` three ``(nb, *batch)`` arrays each (world axes);
    ``depth`` ``(*batch)``, the deepest penetration between any two non-adjacent segments
    (length units, ≥ 0).
    """
    nb, h, sc = prm.nb, 0.5 * prm.side, prm.self_contact
    Rst, pst, vst = kin.Rst, kin.pst, kin.vst
    w_w = [al.dot(Rst[a], vst[:3]) for a in range(3)]
    v_w = [al.dot(Rst[a], vst[3:]) for a in range(3)]
    offs = pair_offsets(nb)
    like = pst[0]
    if al.POINT_BRANCHES and jnp.ndim(like) == 1:
        return _branched(prm, h, sc, Rst, pst, w_w, v_w)

    def split(x):
        return split_pairs(jnp.broadcast_to(jnp.asarray(x, like.dtype), like.shape), nb)

    RA, RB = [[None] * 3 for _ in range(3)], [[None] * 3 for _ in range(3)]
    for a in range(3):
        for b in range(3):
            RA[a][b], RB[a][b] = split(Rst[a][b])
    pA, pB = zip(*[split(x) for x in pst], strict=True)
    wA, wB = zip(*[split(x) for x in w_w], strict=True)
    vA, vB = zip(*[split(x) for x in v_w], strict=True)
    F, MA, MB, depth = pair_contact(h, sc, (RA, list(pA), list(wA), list(vA)), (RB, list(pB), list(wB), list(vB)))

    def gather(xa, xb):
        """Pair values on A (xa) and on B (xb) summed onto their bodies, (nb, *batch)."""
        out, start = None, 0
        pad_batch = [(0, 0)] * (jnp.ndim(like) - 1)
        for k in offs:
            n = nb - k
            # Body b takes pair (b − k, b) before pair (b, b + k): the kernel's order (_branched).
            on_b = jnp.pad(xb[start:start + n], [(k, 0)] + pad_batch)
            out = on_b if out is None else out + on_b
            out = out + jnp.pad(xa[start:start + n], [(0, k)] + pad_batch)
            start += n
        return out

    Fb = [gather(-F[a], F[a]) for a in range(3)]
    Mb = [gather(MA[a], MB[a]) for a in range(3)]
    return Fb, Mb, al.lead_reduce(jnp.maximum, depth, (0,))


def _branched(prm, h, sc, Rst, pst, w_w, v_w):
    """:func:`self_contact_forces` for one candidate, each pair under a ``lax.cond`` on its
    bounding spheres (module doc), for the fused kernel."""
    nb = prm.nb
    dtype = pst[0].dtype
    at = lambda x, i: x if al.is_const(x) else x[i]  # noqa: E731
    body = [([[at(Rst[a][b], i) for b in range(3)] for a in range(3)], [at(x, i) for x in pst],
             [at(x, i) for x in w_w], [at(x, i) for x in v_w]) for i in range(nb)]
    F = [[jnp.zeros((), dtype)] * 3 for _ in range(nb)]
    M = [[jnp.zeros((), dtype)] * 3 for _ in range(nb)]
    depth = jnp.zeros((), dtype)
    reach = 3.0 * (2.0 * h) ** 2  # (√3 side)²: circumscribed spheres of two cubes touch
    for i, j in pairs(nb):
        A, B = body[i], body[j]
        dd = al.vsub(B[1], A[1])
        near = al.dot(dd, dd) < reach

        def on(A=A, B=B):
            sat = separation(h, A, B)

            def forces(sat=sat):
                return [jnp.asarray(x, dtype) for x in (*sum(contact(h, sc, A, B, sat), []), sat[0])]

            def clear(sat=sat):
                return [jnp.zeros((), dtype)] * 9 + [jnp.asarray(sat[0], dtype)]

            return jax.lax.cond(sat[0] > 0, forces, clear)

        def off():
            return [jnp.zeros((), dtype)] * 10

        out = jax.lax.cond(near, on, off)
        f, ma, mb, dp = out[0:3], out[3:6], out[6:9], out[9]
        F[i] = al.vsub(F[i], f)
        F[j] = al.vadd(F[j], f)
        M[i] = al.vadd(M[i], ma)
        M[j] = al.vadd(M[j], mb)
        depth = jnp.maximum(depth, dp)
    Fb = [jnp.stack([F[b][a] for b in range(nb)]) for a in range(3)]
    Mb = [jnp.stack([M[b][a] for b in range(nb)]) for a in range(3)]
    return Fb, Mb, depth


__all__ = ["contact", "pair_contact", "pair_offsets", "pairs", "self_contact_forces", "separation", "split_pairs"]
