"""Forward kinematics of the floating chain, batch last, and the standard initial pose.

Child pose in parent coordinates: rotation ``E = Rot(u, q)`` about the hinge axis u (parent
frame) and origin ``o = r_p − E r_c`` (hinge point r_p in the parent frame, r_c in the child
frame).  The child's body-frame spatial velocity is ``Eᵀ [ω; v − o × ω] + S q̇`` with the
motion subspace ``S = [u; r_c × u]`` in child coordinates.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..model.state import State, broadcast_state
from ..model.system import System
from ..model.terrain import Plane
from . import algebra as al
from .params import Params
from .relief import has_relief, relief_gap


class Kinematics:
    """Per-body kinematics of a state, as lists of ``(*batch)`` scalars plus stacked copies.

    Attributes:
        R: nb rotations body → world, each a 3×3 nested list.
        p: nb world COM positions (3-lists).  v: nb body-frame velocities ``[ω; v]`` (6-lists).
        E, o, S: per joint, the child rotation and origin in parent coordinates and the motion
            subspace (child frame).
        Rst, pst, vst: the same stacked over bodies, ``(nb, *batch)`` arrays
            (``Rst[a][b]``, ``pst[a]``, ``vst[a]``).
    """

    def __init__(self, prm: Params, state: State):
        quat, pos, vel = state.quat, state.pos, state.vel
        R = [al.quat_matrix([quat[i] for i in range(4)])]
        p = [[pos[0], pos[1], pos[2]]]
        v = [[vel[i] for i in range(6)]]
        cq, sq = al.barrier((jnp.cos(state.q), jnp.sin(state.q)))
        E_, o_, S_ = [], [], []
        for j in range(prm.nj):
            u, rp, rc = prm.axis[j], prm.rp[j], prm.rc[j]
            E = al.axis_angle(u, cq[j], sq[j])
            o = al.vsub(rp, al.matvec(E, rc))
            S = [u[0], u[1], u[2]] + al.cross(rc, u)
            Rp, pp, vp = R[-1], p[-1], v[-1]
            w_, l_ = vp[:3], vp[3:]
            vw = al.matTvec(E, w_)
            vl = al.matTvec(E, al.vsub(l_, al.cross(o, w_)))
            Rc, pc, vc = al.barrier(
                (al.matmul(Rp, E), al.vadd(pp, al.matvec(Rp, o)), al.vadd(vw + vl, al.scale(S, state.qd[j])))
            )
            R.append(Rc)
            p.append(pc)
            v.append(vc)
            E_.append(E)
            o_.append(o)
            S_.append(S)
        self.R, self.p, self.v, self.E, self.o, self.S = R, p, v, E_, o_, S_
        like = state.time
        Rst = [[al.stack_like([Ri[a][b] for Ri in R], like) for b in range(3)] for a in range(3)]
        pst = [al.stack_like([pi[a] for pi in p], like) for a in range(3)]
        vst = [al.stack_like([vi[a] for vi in v], like) for a in range(6)]
        self.Rst, self.pst, self.vst = al.barrier((Rst, pst, vst))


def contact_offsets(prm: Params, kin: Kinematics):
    """Offsets ``d = R r`` of every contact point from its body's COM, world axes: three
    ``(nb, P, *batch)`` arrays."""
    e = lambda x: x[:, None]  # (nb, *batch) -> (nb, 1, *batch)  # noqa: E731
    return [al.total(al.mul(e(kin.Rst[a][b]), prm.cpts[b]) for b in range(3)) for a in range(3)]


def point_positions(prm: Params, kin: Kinematics):
    """World positions of every contact point: three ``(nb, P, *batch)`` arrays."""
    d = contact_offsets(prm, kin)
    return [kin.pst[a][:, None] + d[a] for a in range(3)]


def point_velocities(prm: Params, kin: Kinematics, d=None):
    """World velocities ``R v + (R ω) × d`` of every contact point: three ``(nb, P, *batch)`` arrays."""
    d = contact_offsets(prm, kin) if d is None else d
    e = lambda x: x[:, None]  # noqa: E731
    w_w = [al.dot(kin.Rst[a], kin.vst[:3]) for a in range(3)]
    v_w = [al.dot(kin.Rst[a], kin.vst[3:]) for a in range(3)]
    wxd = al.cross([e(x) for x in w_w], d)
    return [e(v_w[a]) + wxd[a] for a in range(3)]


def forward_kinematics(system: System, state: State) -> Kinematics:
    """:class:`Kinematics` of ``state`` (any batch shape)."""
    return Kinematics(Params(system, len(state.batch_shape), vary=False), state)


def initial_state(
    system: System,
    x: float = 0.0,
    clearance: float = 0.0,
    q=None,
    qd=None,
    vel=None,
    batch_shape: tuple[int, ...] = (),
) -> State:
    """The straight worm lying along +x on the terrain at (x, 0), ``clearance`` above it.

    It lies on the terrain's base plane (:meth:`~snakejax.model.terrain.Terrain.base_normal`),
    lifted by the terrain's :meth:`~snakejax.model.terrain.Terrain.relief` so that it never
    starts inside a bump.  On a sloped plane the body is pitched to lie flat on the slope.  ``q``, ``qd`` (nj, *batch)
    and ``vel`` (6, *batch) override the zero joint angles, rates and base velocity (a
    (nj,) or (6,) vector is shared by the batch).  The friction anchors start at the contact
    points.  Returns a :class:`State` of batch shape ``batch_shape``.
    """
    spec = system.spec
    f = system.dtype
    nb, nj, a = spec.n_segments, spec.n_joints, spec.side
    terrain = system.terrain
    x = jnp.asarray(x, f)
    zero = jnp.zeros((), f)
    n = [jnp.asarray(c, f) for c in terrain.base_normal(x, zero)]
    t = terrain.uphill(x, zero)
    ground = [x, zero, jnp.asarray(terrain.base_height(x, zero), f)]
    # A family of terrains (one per candidate, batch last) gives every candidate its own start.
    tb = tuple(terrain.batch_shape)
    batch_shape = jnp.broadcast_shapes(tuple(batch_shape), tb)
    shape = jnp.broadcast_shapes(*(jnp.shape(c) for c in (*n, *t, ground[2])))
    n, t = [jnp.broadcast_to(c, shape) for c in n], [jnp.broadcast_to(c, shape) for c in t]
    ground = [jnp.broadcast_to(c, shape) for c in ground]
    zero_b = jnp.zeros(shape, f)
    pos = jnp.stack([ground[k] + n[k] * (a / 2 + clearance) for k in range(3)])
    # Pitch the base so its +x axis lies along the uphill tangent: rotation about +y by -atan(t_z/t_x).
    pitch = -jnp.arctan2(t[2], t[0])
    quat = jnp.stack([jnp.cos(pitch / 2), zero_b, jnp.sin(pitch / 2), zero_b]).astype(f)
    P = system.contact_points.shape[0]
    one = State(
        pos=jnp.zeros(3, f), quat=jnp.zeros(4, f), vel=jnp.zeros(6, f), q=jnp.zeros(nj, f), qd=jnp.zeros(nj, f),
        anchor=jnp.zeros((3, nb, P), f), time=zero,
    )
    state = broadcast_state(one, batch_shape)
    lead = (1,) * (len(batch_shape) - len(shape))  # the terrain's batch is the trailing one
    pos = jnp.broadcast_to(jnp.reshape(pos, (3,) + lead + shape), (3,) + batch_shape)
    quat = jnp.broadcast_to(jnp.reshape(quat, (4,) + lead + shape), (4,) + batch_shape)
    state = State(**{**_fields(state), "pos": pos, "quat": quat})
    for name, arr, lead in (("q", q, nj), ("qd", qd, nj), ("vel", vel, 6)):
        if arr is None:
            continue
        arr = jnp.asarray(arr, f)
        if arr.shape == (lead,):
            arr = jnp.reshape(arr, (lead,) + (1,) * len(batch_shape))
        try:
            arr = jnp.broadcast_to(arr, (lead,) + batch_shape)
        except ValueError:
            raise ValueError(
                f"initial_state: {name} must have shape ({lead},) or ({lead}, *batch) = {(lead,) + batch_shape}, "
                f"got {arr.shape}"
            ) from None
        state = State(**{**_fields(state), name: arr})
    kin = forward_kinematics(system, state)
    prm = Params(system, len(batch_shape), vary=False)
    pts = point_positions(prm, kin)
    if not isinstance(terrain, Plane):
        # Lift the worm along the base normal until no contact point (corner or relief probe)
        # is below the relief.
        gap = al.lead_reduce(jnp.maximum, terrain.height(pts[0], pts[1]) - pts[2], (0, 1))
        if has_relief(prm):
            gap = jnp.maximum(gap, relief_gap(prm, kin))
        lift = jnp.maximum(gap, 0.0) / n[2]
        shift = [jnp.broadcast_to(n[k] * lift, batch_shape) for k in range(3)]
        pos = jnp.stack([state.pos[k] + shift[k] for k in range(3)])
        pts = [p + s for p, s in zip(pts, shift, strict=True)]
        state = State(**{**_fields(state), "pos": pos})
    return State(**{**_fields(state), "anchor": jnp.stack(pts)})


def _fields(state: State) -> dict:
    return {k: getattr(state, k) for k in ("pos", "quat", "vel", "q", "qd", "anchor", "time")}
