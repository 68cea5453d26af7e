"""Penalty ground contact: per-point normal spring-damper and regularised Coulomb friction.

See :class:`snakejax.model.system.ContactParams` for the force laws.  Everything is vectorised over
bodies × points; the result is one body-frame wrench per body about its COM.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..model.system import System
from .kinematics import Kinematics, point_positions, point_velocities

_TINY = 1e-30


def contact_forces(
    system: System, kin: Kinematics, anchor: Float[Array, "nb P 3"]
) -> tuple[Float[Array, "nb 6"], Float[Array, "nb P 3"], Float[Array, "nb P"]]:
    """Ground reaction on every body.

    Args:
        system: the model (terrain and contact constants are read from it).
        kin: forward kinematics of the current state.
        anchor: friction anchors from the previous step (``"anchor"`` model only).

    Returns:
        ``(wrench, new_anchor, depth)``: body-frame wrenches ``[n; f]`` about each COM, shape
        (nb, 6); the updated anchors (nb, P, 3); penetration depth per point (nb, P), ≥ 0.
    """
    cp = system.contact
    terrain = system.terrain
    pw = point_positions(system, kin)
    vw = point_velocities(system, kin)
    flat_p = pw.reshape(-1, 3)
    h = jax.vmap(terrain.height)(flat_p[:, 0], flat_p[:, 1]).reshape(pw.shape[:2])
    n = jax.vmap(terrain.normal)(flat_p[:, 0], flat_p[:, 1]).reshape(pw.shape)
    depth = (h - pw[..., 2]) * n[..., 2]
    touching = depth > 0
    vn = jnp.sum(vw * n, axis=-1)
    fn = jnp.where(touching, jnp.maximum(cp.stiffness * depth - cp.damping * vn, 0.0), 0.0)
    vt = vw - vn[..., None] * n
    fmax = cp.friction * fn
    if cp.friction_model == "anchor":
        delta = pw - anchor
        delta_t = delta - jnp.sum(delta * n, axis=-1, keepdims=True) * n
        trial = -cp.tangential_stiffness * delta_t - cp.tangential_damping * vt
        norm = jnp.sqrt(jnp.sum(trial * trial, axis=-1) + _TINY)
        slipping = norm > fmax
        scale = jnp.where(slipping, fmax / norm, 1.0)
        ft = trial * scale[..., None]
        kt = jnp.maximum(cp.tangential_stiffness, _TINY)
        slid = pw + ft / kt
        new_anchor = jnp.where(
            touching[..., None], jnp.where(slipping[..., None], slid, anchor), pw
        )
    else:
        speed = jnp.sqrt(jnp.sum(vt * vt, axis=-1) + cp.velocity_eps**2)
        ft = -(fmax / speed)[..., None] * vt
        new_anchor = pw
    force_world = fn[..., None] * n + ft
    force_body = jnp.einsum("bji,bpj->bpi", kin.R, force_world)  # Rᵀ F
    moment = jnp.cross(system.contact_points[None], force_body)
    wrench = jnp.concatenate([moment.sum(1), force_body.sum(1)], axis=-1)
    return wrench, new_anchor, jnp.maximum(depth, 0.0)
