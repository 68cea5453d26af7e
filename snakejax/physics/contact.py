"""Penalty ground contact, self-contact and gravity: one body-frame wrench per segment.

Per contact point (laws of :class:`snakejax.model.system.ContactParams`): penetration depth
``d = (h(x, y) − p_z) n_z`` and normal velocity ``v_n = v·n``; normal force
``f_n = max(0, k d − c v_n)`` while ``d > 0`` (never pulls); friction either

* ``"anchor"``: an elasto-plastic tangential spring to a ground anchor,
  ``f_t = −k_t δ_t − c_t v_t`` clipped to the cone ``|f_t| ≤ μ f_n``; while clipped the anchor
  slides so the spring stays on the cone (``a ← p + f_t / k_t``), and off contact the anchor
  is reset to the point; or
* ``"velocity"``: ``f_t = −μ f_n v_t / sqrt(|v_t|² + ε²)``.

Self-contact between non-adjacent segments (:mod:`snakejax.physics.collision`) and the
probes at the relief's peaks (:mod:`snakejax.physics.relief`) add their forces and moments
when the system has them.  The wrench on body i about its COM, in its own frame, is ``[Rᵀ Σ d × F; Rᵀ (Σ F + m g)]``
with ``d`` the point's offset from the COM and ``F = f_n n + f_t`` (world).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import algebra as al
from .collision import self_contact_forces
from .kinematics import Kinematics, contact_offsets, point_velocities
from .params import Params
from .relief import has_relief, relief_forces


def contact_wrenches(prm: Params, kin: Kinematics, anchor):
    """Contact plus gravity on every body.

    Args:
        prm: the model read at trace time.  kin: kinematics of the current state.
        anchor: (3, nb, P, *batch) friction anchors from the previous step.

    Returns:
        ``(f_ext, new_anchor, depth)``: six ``(nb, *batch)`` arrays ``[n; f]`` (body frame,
        about each COM); the updated anchors (3, nb, P, *batch); each candidate's deepest
        penetration ``(*batch)`` (≥ 0, length units).
    """
    Rst, pst = kin.Rst, kin.pst
    d = contact_offsets(prm, kin)
    pw = [pst[a][:, None] + d[a] for a in range(3)]
    vw = point_velocities(prm, kin, d)
    # d, pw, vw are not materialised: recomputing them in each consumer (a dozen flops per
    # point) is cheaper than writing and re-reading nine (nb, P, *batch) arrays.
    h, n = prm.ground(pw[0], pw[1])
    depth = al.mul(al.sub(h, pw[2]), n[2])
    if al.POINT_BRANCHES and jnp.ndim(depth) == 2:
        F, new_anchor = _branched(prm, h, n, depth, pw, vw, anchor)
    else:
        F, new_anchor = point_forces(prm, h, n, depth, pw, vw, anchor)
    F, new_anchor, depth = al.barrier((F, new_anchor, depth))
    Fsum = [al.lead_reduce(jnp.add, x, (1,)) for x in F]
    Msum = [al.lead_reduce(jnp.add, x, (1,)) for x in al.cross(d, F)]
    if prm.self_contact is not None:
        Fs, Ms, _ = self_contact_forces(prm, kin)
        Fsum = [Fsum[a] + Fs[a] for a in range(3)]
        Msum = [Msum[a] + Ms[a] for a in range(3)]
    relief_depth = None
    if has_relief(prm):
        Fr, Mr, relief_depth = relief_forces(prm, kin)
        Fsum = [Fsum[a] + Fr[a] for a in range(3)]
        Msum = [Msum[a] + Mr[a] for a in range(3)]
    # Body frame: f = Rᵀ (Σ F + m g), n = Rᵀ Σ d × F.
    mcol, _ = prm.mass_col()
    Fg = [al.add(Fsum[a], al.mul(mcol, prm.gravity[a])) for a in range(3)]
    f_lin = [al.dot([Rst[b][a] for b in range(3)], Fg) for a in range(3)]
    f_ang = [al.dot([Rst[b][a] for b in range(3)], Msum) for a in range(3)]
    depth_max = jnp.maximum(al.lead_reduce(jnp.maximum, depth, (0, 1)), 0.0)
    if relief_depth is not None:
        depth_max = jnp.maximum(depth_max, relief_depth)
    return al.barrier(f_ang + f_lin), new_anchor, depth_max


def point_forces(prm: Params, h, n, depth, pw, vw, anchor):
    """The contact law at points of any shape (module doc).

    ``h`` ground height, ``n`` (3) ground normal, ``depth`` penetration, ``pw`` (3) and ``vw``
    (3) world position and velocity of the points, ``anchor`` (3) their friction anchors.
    Returns ``(F, new_anchor)``: the world force on each point (3) and the updated anchors
    (a stacked (3, ...) array).  A point with ``depth <= 0`` gets a zero force and its anchor
    reset to the point.
    """
    touching = depth > 0
    vn = al.dot(vw, n)
    fn = jnp.where(touching, jnp.maximum(al.sub(al.mul(prm.k, depth), al.mul(prm.c, vn)), 0.0), 0.0)
    vt = [al.sub(vw[a], al.mul(vn, n[a])) for a in range(3)]
    fmax = al.mul(prm.mu, fn)
    if prm.friction_model == "anchor":
        delta = [pw[a] - anchor[a] for a in range(3)]
        dn = al.dot(delta, n)
        delta_t = [al.sub(delta[a], al.mul(dn, n[a])) for a in range(3)]
        trial = [al.sub(al.mul(al.neg(prm.kt), delta_t[a]), al.mul(prm.ct, vt[a])) for a in range(3)]
        norm = jnp.sqrt(al.dot(trial, trial) + al.TINY)
        slipping = norm > fmax
        ratio = jnp.where(slipping, fmax / norm, 1.0)
        ft = [al.mul(trial[a], ratio) for a in range(3)]
        kt = max(prm.kt, al.TINY) if al.is_const(prm.kt) else jnp.maximum(prm.kt, al.TINY)
        inv_kt = 1.0 / kt
        new_anchor = jnp.stack(
            [jnp.where(touching, jnp.where(slipping, pw[a] + al.mul(ft[a], inv_kt), anchor[a]), pw[a]) for a in range(3)]
        )
    else:
        g = -fmax * jax.lax.rsqrt(al.dot(vt, vt) + al.mul(prm.eps, prm.eps))
        ft = [al.mul(g, vt[a]) for a in range(3)]
        new_anchor = jnp.stack([jnp.broadcast_to(x, fn.shape) for x in pw])
    F = [al.add(al.mul(fn, n[a]), ft[a]) for a in range(3)]  # (nb, P, *batch) world
    return F, new_anchor


def _branched(prm: Params, h, n, depth, pw, vw, anchor):
    """:func:`point_forces` of one candidate's (nb, P) points, each under a ``lax.cond`` on
    ``depth > 0``.

    Traced only for the fused kernel (:data:`snakejax.physics.algebra.POINT_BRANCHES`),
    which lowers the conditional to a branch per lane group: a group in which no lane's
    point touches skips the contact law.  That is exact: off contact the law gives zero
    force and resets the anchor to the point, which is what the other branch returns.
    """
    nb, P = jnp.shape(depth)

    def at(x, b, p):
        return x if al.is_const(x) else jnp.broadcast_to(x, (nb, P))[b, p]

    F = [[[None] * P for _ in range(nb)] for _ in range(3)]
    A = [[[None] * P for _ in range(nb)] for _ in range(3)]
    for b in range(nb):
        for p in range(P):
            # Each point's values are picked out here, so a branch closes over (and reverse
            # mode sends cotangents to) that point's scalars only.
            pt = [at(x, b, p) for x in pw]
            hp, np_, vp = at(h, b, p), [at(x, b, p) for x in n], [at(x, b, p) for x in vw]
            dp, ap = depth[b, p], [anchor[k][b, p] for k in range(3)]

            def on(pt=pt, hp=hp, np_=np_, vp=vp, dp=dp, ap=ap):
                f, a = point_forces(prm, hp, np_, dp, pt, vp, ap)
                return [jnp.asarray(x, depth.dtype) for x in f], [a[k] for k in range(3)]

            def off(pt=pt):
                return [jnp.zeros((), depth.dtype)] * 3, [jnp.asarray(x, depth.dtype) for x in pt]

            f, a = jax.lax.cond(depth[b, p] > 0, on, off)
            for k in range(3):
                F[k][b][p], A[k][b][p] = f[k], a[k]
    F = [jnp.stack([jnp.stack(row) for row in F[k]]) for k in range(3)]
    new_anchor = jnp.stack([jnp.stack([jnp.stack(row) for row in A[k]]) for k in range(3)])
    return F, new_anchor
