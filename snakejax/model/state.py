"""The traced dynamic state of a batch of worms, candidate axes last.

Every leaf is axis-first, batch-last: ``(..., *batch)``.  A single worm is batch shape
``()``; a population of B candidates is ``(B,)``; recorded frames of one rollout can be a
batch too (``(T,)``).  The engine (:mod:`snakejax.physics`) is elementwise over the batch,
so a candidate's result does not depend on where it sits in the batch.
"""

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
        pos: (3, *batch) world position of the base (segment 0) centre of mass (length).
        quat: (4, *batch) unit quaternion (w, x, y, z), base frame → world.
        vel: (6, *batch) base spatial velocity ``[ω; v]`` in the base frame: angular velocity
            (rad/s) and the velocity of the base COM (length/s), both in base coordinates.
        q: (nj, *batch) hinge angles (rad).
        qd: (nj, *batch) hinge rates (rad/s).
        anchor: (3, nb, P, *batch) world anchors of the elasto-plastic friction springs
            (:class:`snakejax.model.system.ContactParams`), component first; reset to the
            contact point itself off contact.
        time: (*batch) simulated time (s).
    """

    pos: Float[Array, " 3 *batch"]
    quat: Float[Array, " 4 *batch"]
    vel: Float[Array, " 6 *batch"]
    q: Float[Array, " nj *batch"]
    qd: Float[Array, " nj *batch"]
    anchor: Float[Array, " 3 nb P *batch"]
    time: Float[Array, " *batch"]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(jnp.shape(self.time))

    @property
    def qvel(self) -> Float[Array, " nv *batch"]:
        """All generalized velocities ``[ω, v, qd]`` (nv = 6 + nj)."""
        return jnp.concatenate([self.vel, self.qd])

    def lane(self, index) -> "State":
        """The state of one candidate (``index`` into the batch axes; an int for batch (B,))."""
        index = index if isinstance(index, tuple) else (index,)
        return jax.tree_util.tree_map(lambda x: x[(Ellipsis,) + index], self)


def broadcast_state(state: State, batch_shape: tuple[int, ...]) -> State:
    """One state (batch shape ``()``) repeated over ``batch_shape``."""
    batch_shape = tuple(int(b) for b in batch_shape)
    if any(b < 1 for b in batch_shape):
        raise ValueError(f"batch shape must be positive, got {batch_shape}")
    if state.batch_shape != ():
        raise ValueError(f"broadcast_state expects a single state (batch shape ()), got {state.batch_shape}")
    k = len(batch_shape)
    return jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(jnp.reshape(x, jnp.shape(x) + (1,) * k), jnp.shape(x) + batch_shape), state
    )


def frames(records: State, first: State | None = None) -> State:
    """Recorded states of one worm (leaves ``(T, ...)``, e.g. ``Trajectory.states`` of a batch-()
    run) as one :class:`State` whose batch axis is time, ``(..., T)``; ``first`` (batch ())
    is prepended as frame 0 (e.g. the initial state)."""
    out = jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, -1), records)
    if first is not None:
        out = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[..., None], b], -1), first, out)
    return out


def stack_states(states, axis: int = -1) -> State:
    """Stack single states (a list) along a new batch axis (default: last)."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs, axis=axis), *states)


def check_state(system: System, state: State) -> tuple[int, ...]:
    """Raise ``ValueError`` naming the field if ``state`` has a wrong shape for ``system`` or
    non-finite values; return its batch shape.  Only concrete values are checked for
    finiteness and a unit quaternion (traced values pass through)."""
    if not isinstance(state, State):
        raise TypeError(f"expected a snakejax State, got {type(state).__name__}")
    spec = system.spec
    nb, nj, P = spec.n_segments, spec.n_joints, system.contact_points.shape[0]
    batch = tuple(jnp.shape(state.time))
    shapes = dict(pos=(3,), quat=(4,), vel=(6,), q=(nj,), qd=(nj,), anchor=(3, nb, P))
    for name, lead in shapes.items():
        arr = getattr(state, name)
        if tuple(jnp.shape(arr)) != lead + batch:
            raise ValueError(
                f"State.{name} must have shape {lead + batch} (axes first, batch {batch} last) for this worm, "
                f"got {jnp.shape(arr)}"
            )
    for name in ("pos", "quat", "vel", "q", "qd", "anchor", "time"):
        arr = getattr(state, name)
        if not isinstance(arr, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(arr))):
            raise ValueError(f"State.{name} contains NaN or inf")
    if not isinstance(state.quat, jax.core.Tracer):
        nq = np.linalg.norm(np.asarray(state.quat), axis=0)
        if np.any(np.abs(nq - 1.0) > 1e-3):
            raise ValueError(f"State.quat must be a unit quaternion, got norm {float(np.max(np.abs(nq))):.6g}")
    return batch
