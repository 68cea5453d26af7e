"""The traced dynamic state of one worm, and its standard initial poses."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .system import System


class State(eqx.Module):
    """Generalized coordinates and velocities of the floating chain, plus contact memory.

    Attributes:
        pos: (3,) world position of the base (segment 0) centre of mass.
        quat: (4,) unit quaternion (w, x, y, z), base frame → world.
        vel: (6,) base spatial velocity ``[ω; v]`` in the base frame: angular velocity and
            the velocity of the base COM, both in base coordinates.
        q: (nj,) hinge angles (rad).
        qd: (nj,) hinge rates (rad/s).
        anchor: (nb, P, 3) world anchors of the elasto-plastic friction springs (see
            :class:`snakejax.model.system.ContactParams`); reset to the point itself off contact.
        time: () simulated time (s).
    """

    pos: Float[Array, "3"]
    quat: Float[Array, "4"]
    vel: Float[Array, "6"]
    q: Float[Array, " nj"]
    qd: Float[Array, " nj"]
    anchor: Float[Array, "nb P 3"]
    time: Float[Array, ""]

    @property
    def qvel(self) -> Float[Array, " nv"]:
        """All generalized velocities ``[ω, v, qd]`` (nv = 6 + nj)."""
        return jnp.concatenate([self.vel, self.qd])


def initial_state(
    system: System,
    x: float = 0.0,
    clearance: float = 0.0,
    q=None,
    qd=None,
    vel=None,
) -> State:
    """The straight worm lying along +x on the terrain at (x, 0), ``clearance`` above it.

    On a sloped plane the body is pitched to lie flat on the slope.  ``q``, ``qd`` (nj,) and
    ``vel`` (6,) override the zero joint angles, rates and base velocity.
    """
    spec = system.spec
    f = system.dtype
    nb, nj, a = spec.n_segments, spec.n_joints, spec.side
    terrain = system.terrain
    x = jnp.asarray(x, f)
    zero = jnp.zeros((), f)
    n = terrain.normal(x, zero)
    t = terrain.uphill(x, zero)
    ground = jnp.stack([x, zero, terrain.height(x, zero)])
    pos = ground + n * (a / 2 + clearance)
    # Pitch the base so its +x axis lies along the uphill tangent: rotation about +y by -atan(t_z/t_x).
    pitch = -jnp.arctan2(t[2], t[0])
    quat = jnp.stack([jnp.cos(pitch / 2), zero, jnp.sin(pitch / 2), zero])
    q = jnp.zeros(nj, f) if q is None else jnp.asarray(q, f)
    qd = jnp.zeros(nj, f) if qd is None else jnp.asarray(qd, f)
    vel = jnp.zeros(6, f) if vel is None else jnp.asarray(vel, f)
    for name, arr, shape in (("q", q, (nj,)), ("qd", qd, (nj,)), ("vel", vel, (6,))):
        if arr.shape != shape:
            raise ValueError(f"initial_state: {name} must have shape {shape}, got {arr.shape}")
    state = State(
        pos=pos,
        quat=quat,
        vel=vel,
        q=q,
        qd=qd,
        anchor=jnp.zeros((nb, system.contact_points.shape[0], 3), f),
        time=zero,
    )
    from ..physics.kinematics import forward_kinematics, point_positions

    kin = forward_kinematics(system, state)
    return eqx.tree_at(lambda s: s.anchor, state, point_positions(system, kin))


def check_state(system: System, state: State) -> None:
    """Raise ``ValueError`` naming the field if ``state`` has a wrong shape or non-finite values.

    Only concrete values are checked for finiteness (traced values pass through).
    """
    spec = system.spec
    nb, nj, P = spec.n_segments, spec.n_joints, system.contact_points.shape[0]
    shapes = dict(pos=(3,), quat=(4,), vel=(6,), q=(nj,), qd=(nj,), anchor=(nb, P, 3), time=())
    for name, shape in shapes.items():
        arr = getattr(state, name)
        if jnp.shape(arr) != shape:
            raise ValueError(f"State.{name} must have shape {shape} for this worm, got {jnp.shape(arr)}")
        if not isinstance(arr, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(arr))):
            raise ValueError(f"State.{name} contains NaN or inf")
    if not isinstance(state.quat, jax.core.Tracer):
        nq = float(np.linalg.norm(np.asarray(state.quat)))
        if abs(nq - 1.0) > 1e-3:
            raise ValueError(f"State.quat must be a unit quaternion, got norm {nq:.6g}")
