"""Terrain: the ground the worm walks on, behind an elementwise height/normal interface.

A terrain answers two questions at horizontal points (x, y), arrays of any one shape (every
contact point of every candidate at once): the ground height ``h(x, y)`` and the outward unit
normal ``n(x, y)``, returned component first as a tuple ``(n_x, n_y, n_z)`` of arrays of
that shape (or broadcastable to it).  Contact uses the first-order signed distance
``φ(p) = (p_z − h(x, y)) · n_z``, exact for a plane, so a height field only needs to implement
:meth:`Terrain.height` and :meth:`Terrain.normal` with elementwise JAX operations.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


class Terrain(eqx.Module):
    """Interface: ground height and unit normal at horizontal points (elementwise)."""

    @abc.abstractmethod
    def height(self, x: Float[ArrayLike, "*s"], y: Float[ArrayLike, "*s"]) -> Float[Array, "*s"]:
        """Ground height (length units) below each point."""

    @abc.abstractmethod
    def normal(self, x: Float[ArrayLike, "*s"], y: Float[ArrayLike, "*s"]) -> tuple[Array, Array, Array]:
        """Outward unit normal ``(n_x, n_y, n_z)``, each broadcastable to the shape of ``x``."""

    def uphill(self, x, y) -> tuple[Array, Array, Array]:
        """Unit tangent of the ground in the x-z plane pointing towards +x (the travel
        direction): ``(n_z, 0, −n_x) / |·|``, component first."""
        n = self.normal(x, y)
        shape = jnp.shape(x)
        tx, tz = jnp.broadcast_to(n[2], shape), jnp.broadcast_to(-n[0], shape)
        inv = 1.0 / jnp.sqrt(tx * tx + tz * tz)
        return tx * inv, jnp.zeros_like(tx), tz * inv


class Plane(Terrain):
    """A plane through the origin rising ``slope`` per unit of +x (slope ratio s = tan θ).

    ``slope`` is a traced leaf, so a batch of terrains is ``vmap``-able.  Gravity stays along
    −z; the ground tilts.
    """

    slope: Float[Array, ""]

    def __init__(self, slope=0.0):
        slope = jnp.asarray(slope, dtype=jnp.result_type(float))
        if slope.shape != ():
            raise ValueError(f"Plane.slope must be a scalar, got shape {slope.shape}")
        self.slope = slope

    def height(self, x, y):
        return self.slope * jnp.asarray(x)

    def normal(self, x, y):
        s = self.slope
        inv = 1.0 / jnp.sqrt(1.0 + s * s)
        return -s * inv, jnp.zeros_like(s), inv
