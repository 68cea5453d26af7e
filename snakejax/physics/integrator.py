"""One time step: equations of motion, then semi-implicit Euler or RK4.

Equations of motion (:func:`derivative`): kinematics → contact and gravity → passive torques
→ articulated-body dynamics.  The integrators:

* ``"semi_implicit"`` (default, symplectic Euler): velocities are updated with the
  accelerations at the current state, then positions with the new velocities.  The base
  velocity is updated in world-aligned axes, where a free body's velocity is constant (the
  body-frame update would integrate the frame's rotation −ω × v explicitly and spiral energy
  outwards); the orientation advances by the exact exponential of the new angular velocity
  and is re-normalised.
* ``"rk4"``: classical fourth-order Runge–Kutta on (pos, quat, vel, q, qd), the quaternion
  re-normalised at the end and the friction anchors taken from the first stage — a
  high-order reference for smooth (contact-free) motion.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..model.state import State
from . import algebra as al
from .contact import contact_wrenches
from .dynamics import articulated_body, passive_torques
from .kinematics import Kinematics
from .params import Params

METHODS = ("semi_implicit", "rk4")


def accelerations(prm: Params, state: State, kin: Kinematics, tau):
    """``(a0, qdd, new_anchor, depth)`` of ``state`` under applied hinge torques ``tau`` (nj, *batch)."""
    f_ext, new_anchor, depth = contact_wrenches(prm, kin, state.anchor)
    tau_total = al.mul(prm.actuator, tau) + passive_torques(prm, state.q, state.qd)
    a0, qdd = articulated_body(prm, kin, al.rows(state.qd), al.rows(tau_total), f_ext)
    return a0, qdd, new_anchor, depth


def step_with_depth(prm: Params, state: State, kin: Kinematics, tau, dt, method: str = "semi_implicit"):
    """Advance ``state`` (whose kinematics are ``kin``) one step of ``dt`` (s); returns the new
    state and each candidate's deepest penetration at the start state ``(*batch)``."""
    a0, qdd, new_anchor, depth = accelerations(prm, state, kin, tau)
    if method == "rk4":
        return _rk4(prm, state, kin, tau, dt, a0, qdd, new_anchor), depth
    R0 = kin.R[0]
    w, v = al.rows(state.vel)[:3], al.rows(state.vel)[3:]
    w_new = [w[a] + dt * a0[a] for a in range(3)]
    wxv = al.cross(w, v)
    w_world = al.matvec(R0, w_new)
    v_world = al.matvec(R0, [v[a] + dt * (a0[3 + a] + wxv[a]) for a in range(3)])
    qd = state.qd + dt * jnp.stack(qdd)
    pos = state.pos + dt * jnp.stack(v_world)
    # quat ⊗ exp(dt · R0ᵀ w_world); R0ᵀ w_world is w_new up to rounding.
    quat = al.quat_mul(al.rows(state.quat), al.quat_exp([dt * x for x in al.matTvec(R0, w_world)]))
    quat = al.quat_normalize(quat)
    R1 = al.quat_matrix(quat)
    vel = al.matTvec(R1, w_world) + al.matTvec(R1, v_world)
    new = State(
        pos=pos, quat=jnp.stack(quat), vel=jnp.stack(vel), q=state.q + dt * qd, qd=qd, anchor=new_anchor,
        time=state.time + dt,
    )
    return new, depth


def _rates(kin: Kinematics, state: State, a0, qdd):
    """Time derivatives of (pos, quat, vel, q, qd) as stacked arrays."""
    w = al.rows(state.vel)[:3]
    pos_dot = jnp.stack(al.matvec(kin.R[0], al.rows(state.vel)[3:]))
    quat_dot = jnp.stack([0.5 * x for x in al.quat_mul(al.rows(state.quat), [0.0] + w)])
    return pos_dot, quat_dot, jnp.stack(a0), state.qd, jnp.stack(qdd)


def _rk4(prm: Params, state: State, kin: Kinematics, tau, dt, a0, qdd, anchor) -> State:
    k1 = _rates(kin, state, a0, qdd)

    def shifted(k, h):
        return State(
            pos=state.pos + h * k[0], quat=state.quat + h * k[1], vel=state.vel + h * k[2], q=state.q + h * k[3],
            qd=state.qd + h * k[4], anchor=state.anchor, time=state.time + h,
        )

    def rates_at(s):
        kin = Kinematics(prm, s)
        a, b, _, _ = accelerations(prm, s, kin, tau)
        return _rates(kin, s, a, b)

    k2 = rates_at(shifted(k1, dt / 2))
    k3 = rates_at(shifted(k2, dt / 2))
    k4 = rates_at(shifted(k3, dt))
    comb = [(k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) * (dt / 6) for i in range(5)]
    quat = jnp.stack(al.quat_normalize(al.rows(state.quat + comb[1])))
    return State(
        pos=state.pos + comb[0], quat=quat, vel=state.vel + comb[2], q=state.q + comb[3], qd=state.qd + comb[4],
        anchor=anchor, time=state.time + dt,
    )
