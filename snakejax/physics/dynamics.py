"""Joint passive torques and Featherstone's articulated-body algorithm with a floating base.

Spatial inertias are kept as 3×3 blocks ``[[A, B], [Bᵀ, C]]`` (a segment's own is
``[[I_c, 0], [0, m 1]]`` about its COM).  The transform of an articulated inertia to the
parent, ``Xᵀ I X`` with ``X = [[Eᵀ, 0], [−Eᵀ o×, Eᵀ]]``, is ``A' = E A Eᵀ``, ``B' = E B Eᵀ``,
``C' = E C Eᵀ`` followed by the shift ``A'' = A' − M − Mᵀ − o× C' o×`` (``M = B' o×``),
``B'' = B' + o× C'``, ``C'' = C'``.  The base's 6×6 articulated inertia (SPD) is solved by an
unrolled LDLᵀ (:func:`snakejax.physics.algebra.spd_solve`).
"""

from __future__ import annotations

import jax.numpy as jnp

from . import algebra as al
from .kinematics import Kinematics
from .params import Params


def passive_torques(prm: Params, q, qd):
    """Joint damping plus the stop beyond the limits, (nj, *batch) torque units: ``−c q̇``
    everywhere; above the upper limit ``−k (q − q_hi) − c_lim q̇`` (``"symmetric"``) or
    ``−max(0, k (q − q_hi) + c_lim q̇)`` (``"one-sided"``: the stop pushes, never pulls), and
    alike below the lower limit."""
    over = jnp.maximum(q - prm.joint_upper, 0.0)
    under = jnp.maximum(prm.joint_lower - q, 0.0)
    if prm.stop_law == "one-sided":
        push_hi = jnp.where(over > 0, jnp.maximum(al.add(al.mul(prm.limit_k, over), al.mul(prm.limit_c, qd)), 0.0), 0.0)
        push_lo = jnp.where(under > 0, jnp.maximum(al.sub(al.mul(prm.limit_k, under), al.mul(prm.limit_c, qd)), 0.0), 0.0)
        limit = push_lo - push_hi
    else:
        beyond = (over > 0) | (under > 0)
        limit = al.mul(al.neg(prm.limit_k), over - under) - jnp.where(beyond, al.mul(prm.limit_c, qd), 0.0)
    return limit - prm.joint_damping * qd


def articulated_body(prm: Params, kin: Kinematics, qd, tau, f_ext):
    """Forward dynamics: base and hinge accelerations.

    Args:
        qd, tau: lists of nj ``(*batch)`` hinge rates and total hinge torques.
        f_ext: six ``(nb, *batch)`` arrays, external wrench on each body ``[n; f]`` (body
            frame, about the COM).

    Returns:
        ``(a0, qdd)``: the base's six accelerations (the time derivative of ``State.vel`` in
        base coordinates) and a list of nj hinge accelerations, all ``(*batch)``.
    """
    nb, nj = prm.nb, prm.nj
    A, Bm, C, pA = [], [], [], []
    for i in range(nb):
        Ic = prm.inertia[i]
        m = prm.mass[i]
        Ic = [[Ic[a][b] for b in range(3)] for a in range(3)]
        w, vl = kin.v[i][:3], kin.v[i][3:]
        hw = al.matvec(Ic, w)
        hv = al.scale(vl, m)
        # Bias force crf(v) (I v) = [w × hw + vl × (m vl); w × (m vl)]; vl × (m vl) is exactly zero.
        fe = [f_ext[a][i] for a in range(6)]
        pA.append(al.vsub(al.cross(w, hw) + al.cross(w, hv), fe))
        A.append(Ic)
        Bm.append([[0.0] * 3 for _ in range(3)])
        C.append([[m if a == b else 0.0 for b in range(3)] for a in range(3)])
    # Velocity-product accelerations c_j = v_j × (S_j q̇_j).
    cs, Us, invDs, us = [None] * nj, [None] * nj, [None] * nj, [None] * nj
    for j in range(nj):
        S, w, vl = kin.S[j], kin.v[j + 1][:3], kin.v[j + 1][3:]
        mw, mv = al.scale(S[:3], qd[j]), al.scale(S[3:], qd[j])
        cs[j] = al.cross(w, mw) + al.vadd(al.cross(w, mv), al.cross(vl, mw))
    # Inward pass (cs and the rigid-body pA have tiny cones: fused into their consumers).
    for j in reversed(range(nj)):
        i, S, E, o = j + 1, kin.S[j], kin.E[j], kin.o[j]
        Sw, Sv = S[:3], S[3:]
        Ai, Bi, Ci = A[i], Bm[i], C[i]
        Uw = al.vadd(al.matvec(Ai, Sw), al.matvec(Bi, Sv))
        Uv = al.vadd(al.matTvec(Bi, Sw), al.matvec(Ci, Sv))
        U = Uw + Uv
        invD = 1.0 / al.dot(S, U)
        u = tau[j] - al.dot(S, pA[i])
        U, invD, u = al.barrier((U, invD, u))
        Us[j], invDs[j], us[j] = U, invD, u
        Us_ = al.scale(U, invD)
        Ia_A = al.sym(lambda a, b: al.sub(Ai[a][b], al.mul(Us_[a], Uw[b])))  # noqa: B023 (evaluated at once)
        Ia_B = [[al.sub(Bi[a][b], al.mul(Us_[a], Uv[b])) for b in range(3)] for a in range(3)]
        Ia_C = al.sym(lambda a, b: al.sub(Ci[a][b], al.mul(Us_[3 + a], Uv[b])))  # noqa: B023 (evaluated at once)
        c = cs[j]
        Iac_w = al.vadd(al.matvec(Ia_A, c[:3]), al.matvec(Ia_B, c[3:]))
        Iac_v = al.vadd(al.matTvec(Ia_B, c[:3]), al.matvec(Ia_C, c[3:]))
        pa = al.vadd(al.vadd(pA[i], Iac_w + Iac_v), al.scale(U, al.mul(u, invD)))
        # Xᵀ Ia X.
        ET = al.transpose(E)
        TA, TC = al.matmul(Ia_A, ET), al.matmul(Ia_C, ET)
        A1 = al.sym(lambda a, b: al.dot(E[a], [TA[k][b] for k in range(3)]))  # noqa: B023
        B1 = al.matmul(E, al.matmul(Ia_B, ET))
        C1 = al.sym(lambda a, b: al.dot(E[a], [TC[k][b] for k in range(3)]))  # noqa: B023
        ox = al.skew(o)
        M = al.matmul(B1, ox)
        oxC = al.matmul(ox, C1)
        # −o× C' o× = o×ᵀ C' o× (symmetric).
        A2 = al.sym(lambda a, b: al.sub(al.sub(al.sub(A1[a][b], M[a][b]), M[b][a]), al.dot(oxC[a], [ox[k][b] for k in range(3)])))  # noqa: B023 (evaluated at once)
        B2 = [[al.add(B1[a][b], oxC[a][b]) for b in range(3)] for a in range(3)]
        A[j] = al.sym(lambda a, b: al.add(A[j][a][b], A2[a][b]))  # noqa: B023 (evaluated at once)
        Bm[j] = [[al.add(Bm[j][a][b], B2[a][b]) for b in range(3)] for a in range(3)]
        C[j] = al.sym(lambda a, b: al.add(C[j][a][b], C1[a][b]))  # noqa: B023 (evaluated at once)
        # Xᵀ pa = [E n + o × (E f); E f].
        Ef = al.matvec(E, pa[3:])
        pA[j] = al.vadd(pA[j], al.vadd(al.matvec(E, pa[:3]), al.cross(o, Ef)) + Ef)
        A[j], Bm[j], C[j], pA[j] = al.barrier((A[j], Bm[j], C[j], pA[j]))
    # The base: I_A a0 + p_A = 0.
    M6 = [A[0][a] + Bm[0][a] for a in range(3)] + [[Bm[0][b][a] for b in range(3)] + C[0][a] for a in range(3)]
    a0 = al.barrier([al.neg(x) for x in al.spd_solve(M6, pA[0])])
    # Outward pass.
    a, qdd = a0, []
    for j in range(nj):
        E, o, S = kin.E[j], kin.o[j], kin.S[j]
        aw = al.matTvec(E, a[:3])
        av = al.matTvec(E, al.vsub(a[3:], al.cross(o, a[:3])))
        ap = al.vadd(aw + av, cs[j])
        qj = al.mul(al.sub(us[j], al.dot(Us[j], ap)), invDs[j])
        a, qj = al.barrier((al.vadd(ap, al.scale(S, qj)), qj))
        qdd.append(qj)
    return a0, qdd
