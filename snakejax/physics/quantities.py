"""Derived physical quantities of a state, batch last: centre of mass, energy, momentum."""

from __future__ import annotations

import math

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..model.state import State
from ..model.system import System
from . import algebra as al
from .kinematics import Kinematics
from .params import Params


def com_of(prm: Params, kin: Kinematics) -> list:
    """Whole-body centre of mass from kinematics: three ``(*batch)`` arrays (world, length)."""
    mcol, tot = prm.mass_col()
    return [al.lead_reduce(jnp.add, mcol * kin.pst[a], (0,)) / tot for a in range(3)]


def body_direction(kin: Kinematics) -> tuple[Float[Array, " *batch"], Float[Array, " *batch"]]:
    """The body's horizontal direction ``Σ_i (y_i,y, −y_i,x)``, whose angle is its heading
    (not normalised): each segment's hinge axis (local +y) turned −90° about the vertical.

    Unlike the segments' +x axes, the hinge axes stay horizontal however far the body pitches
    (a curled-up worm still has a heading), and they turn with every yaw joint.
    """
    return al.lead_reduce(jnp.add, kin.Rst[1][1], (0,)), al.neg(al.lead_reduce(jnp.add, kin.Rst[0][1], (0,)))


def heading_error(direction, heading: float) -> Float[Array, " *batch"]:
    """Angle from the target ``heading`` to a horizontal ``direction`` (dx, dy), in (−π, π] (rad)."""
    c, s = math.cos(heading), math.sin(heading)
    dx, dy = direction
    return jnp.arctan2(c * dy - s * dx, c * dx + s * dy)


def _kin(system, state):
    prm = Params(system, len(state.batch_shape))
    return prm, Kinematics(prm, state)


def center_of_mass(system: System, state: State) -> Float[Array, " 3 *batch"]:
    """Whole-body centre of mass in world coordinates (length)."""
    prm, kin = _kin(system, state)
    return jnp.stack(com_of(prm, kin))


def kinetic_energy(system: System, state: State) -> Float[Array, " *batch"]:
    """Σ ½ (m |v|² + ωᵀ I ω) over bodies (mass·length²/s²)."""
    prm, kin = _kin(system, state)
    total = 0.0
    for i in range(prm.nb):
        w, v = kin.v[i][:3], kin.v[i][3:]
        total = al.add(total, 0.5 * (al.mul(prm.mass[i], al.dot(v, v)) + al.dot(w, al.matvec(prm.inertia[i], w))))
    return total


def potential_energy(system: System, state: State) -> Float[Array, " *batch"]:
    """Gravitational potential −Σ m g·p (zero at the world origin)."""
    prm, kin = _kin(system, state)
    mcol, _ = prm.mass_col()
    gp = al.dot(prm.gravity, kin.pst)  # (nb, *batch)
    return -al.lead_reduce(jnp.add, mcol * gp, (0,))


def total_energy(system: System, state: State) -> Float[Array, " *batch"]:
    """Kinetic + gravitational energy (contact springs excluded)."""
    return kinetic_energy(system, state) + potential_energy(system, state)


def momentum(system: System, state: State) -> tuple[Float[Array, " 3 *batch"], Float[Array, " 3 *batch"]]:
    """World linear momentum and angular momentum about the world origin."""
    prm, kin = _kin(system, state)
    lin, ang = [0.0] * 3, [0.0] * 3
    for i in range(prm.nb):
        R, m = kin.R[i], prm.mass[i]
        w, v = kin.v[i][:3], kin.v[i][3:]
        li = al.scale(al.matvec(R, v), m)
        spin = al.matvec(R, al.matvec(prm.inertia[i], w))
        ai = al.vadd(spin, al.cross(kin.p[i], li))
        lin, ang = al.vadd(lin, li), al.vadd(ang, ai)
    like = state.time
    return al.stack_like(lin, like), al.stack_like(ang, like)
