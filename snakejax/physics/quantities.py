"""Derived physical quantities: centre of mass, energy, momentum."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..model.system import System
from .kinematics import forward_kinematics, world_com_velocities


def center_of_mass(system: System, state) -> Float[Array, "3"]:
    """Whole-body centre of mass in world coordinates."""
    kin = forward_kinematics(system, state)
    return system.mass @ kin.p / jnp.sum(system.mass)


def kinetic_energy(system: System, state) -> Float[Array, ""]:
    """Σ ½ (m |v|² + ωᵀ I ω) over bodies."""
    kin = forward_kinematics(system, state)
    w, v = kin.v[:, :3], kin.v[:, 3:]
    rot = jnp.einsum("bi,bij,bj->b", w, system.inertia, w)
    return 0.5 * jnp.sum(system.mass * jnp.sum(v * v, -1) + rot)


def potential_energy(system: System, state) -> Float[Array, ""]:
    """Gravitational potential −Σ m g·p (zero at the world origin)."""
    kin = forward_kinematics(system, state)
    return -jnp.sum(system.mass * (kin.p @ system.gravity))


def total_energy(system: System, state) -> Float[Array, ""]:
    """Kinetic + gravitational energy (contact springs excluded)."""
    return kinetic_energy(system, state) + potential_energy(system, state)


def momentum(system: System, state) -> tuple[Float[Array, "3"], Float[Array, "3"]]:
    """World linear momentum and angular momentum about the world origin."""
    kin = forward_kinematics(system, state)
    vw = world_com_velocities(kin)
    lin = system.mass[:, None] * vw
    spin = jnp.einsum("bij,bjk,bk->bi", kin.R, system.inertia, kin.v[:, :3])
    ang = spin + jnp.cross(kin.p, lin)
    return lin.sum(0), ang.sum(0)
