"""Terrain: the ground the worm walks on, behind a height/normal interface.

A terrain answers two questions at a horizontal point (x, y): the ground height ``h(x, y)``
and the outward unit normal ``n(x, y)``.  Contact uses the first-order signed distance
``φ(p) = (p_z − h(x, y)) · n_z``, exact for a plane, so a bumpy height field only needs to
implement :meth:`height` and :meth:`normal` (a subclass of :class:`Terrain`).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float


class Terrain(eqx.Module):
    """Interface: ground height and normal at a horizontal point."""

    def height(self, x: Float[Array, ""], y: Float[Array, ""]) -> Float[Array, ""]:
        raise NotImplementedError

    def normal(self, x: Float[Array, ""], y: Float[Array, ""]) -> Float[Array, "3"]:
        raise NotImplementedError

    def signed_distance(self, p: Float[Array, "3"]) -> Float[Array, ""]:
        """Distance of point ``p`` above the ground along the normal (negative inside)."""
        n = self.normal(p[0], p[1])
        return (p[2] - self.height(p[0], p[1])) * n[2]

    def uphill(self, x: Float[Array, ""], y: Float[Array, ""]) -> Float[Array, "3"]:
        """Unit tangent of the ground in the x-z plane, pointing towards +x (the travel direction)."""
        n = self.normal(x, y)
        t = jnp.stack([n[2], jnp.zeros_like(n[0]), -n[0]])
        return t / jnp.sqrt(t @ t)


class Plane(Terrain):
    """A plane through the origin rising ``slope`` per unit of +x (slope ratio s = tan θ).

    ``slope`` is a traced leaf, so a batch of terrains is ``vmap``-able.  Gravity stays along
    −z; the ground tilts.
    """

    slope: Float[Array, ""]

    def __init__(self, slope=0.0):
        self.slope = jnp.asarray(slope, dtype=jnp.result_type(float))

    def height(self, x, y):
        return self.slope * x

    def normal(self, x, y):
        s = self.slope
        inv = 1.0 / jnp.sqrt(1.0 + s * s)
        return jnp.stack([-s * inv, jnp.zeros_like(s), inv])
