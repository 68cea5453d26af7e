"""The model read at trace time: :class:`Params`, what every stage of a step reads.

A :class:`~snakejax.model.system.System` leaf that is concrete when traced (a system closed
over by ``jit``) becomes nested Python floats, so the algebra of :mod:`snakejax.physics.algebra`
folds its zeros and ones away; a traced leaf (a system passed as a ``jit`` argument, or one
being differentiated or vmapped over) stays an array, so gradients with respect to it exist.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ..model.system import System
from ..model.terrain import Plane
from . import algebra as al


def _leaf(x):
    """Concrete leaf -> nested Python floats (foldable); traced leaf -> the array itself."""
    if isinstance(x, jax.core.Tracer):
        return x
    a = np.asarray(x, dtype=float)
    return a.tolist() if a.ndim else float(a)


class Params:
    """The system's leaves as trace-time scalars, for a batch of ``batch_ndim`` trailing axes.

    Attributes (shapes of the folded lists follow the :class:`System` fields): ``nb``, ``nj``,
    ``P`` counts; ``mass`` (nb), ``inertia`` (nb, 3, 3), ``axis`` / ``rp`` / ``rc`` (nj, 3)
    joint axes and hinge points; ``joint_damping`` / ``joint_lower`` / ``joint_upper``
    arrays (nj, 1, …) broadcasting against (nj, *batch); contact constants ``k, c, mu, kt,
    ct, eps``; ``gravity`` (3); ``muscle_map`` (nj, nm); ``blowup_speed``; ``side`` (the
    cube side), ``stop_law``; ``self_contact`` ``(k, c, mu, eps)`` or ``None`` (off);
    ``actuator`` the gain on applied hinge torques.  A system's
    :class:`~snakejax.model.variation.ModelVariation` is applied here, to these constants
    (``vary=False``: not, for geometry alone, which no force constant enters).
    """

    def __init__(self, system: System, batch_ndim: int, vary: bool = True):
        spec = system.spec
        f = system.dtype
        self.system = system
        self.dtype = f
        self.batch_ndim = int(batch_ndim)
        self.nb, self.nj, self.P = spec.n_segments, spec.n_joints, int(system.contact_points.shape[0])
        self.mass = _leaf(system.mass)
        self.inertia = _leaf(system.inertia)
        self.axis = _leaf(system.joint_axis)
        self.rp = _leaf(system.joint_parent_point)
        self.rc = _leaf(system.joint_child_point)
        self.joint_damping = self.col(system.joint_damping)
        self.joint_lower = self.col(system.joint_lower)
        self.joint_upper = self.col(system.joint_upper)
        self.limit_k = _leaf(system.limit_stiffness)
        self.limit_c = _leaf(system.limit_damping)
        cp = system.contact_points
        # (1, P, 1, ...) per component, broadcasting against (nb, P, *batch).
        self.cpts = [self.col(cp[:, k], lead=1) for k in range(3)]
        self.gravity = _leaf(system.gravity)
        c = system.contact
        self.friction_model = c.friction_model
        self.k, self.c, self.mu = _leaf(c.stiffness), _leaf(c.damping), _leaf(c.friction)
        self.kt, self.ct, self.eps = _leaf(c.tangential_stiffness), _leaf(c.tangential_damping), _leaf(c.velocity_eps)
        self.terrain = system.terrain
        self.slope = None
        if isinstance(system.terrain, Plane):
            slope = system.terrain.slope
            # A scalar folds; one slope per candidate (*batch) stays an array, broadcasting batch last.
            s = _leaf(slope) if jnp.ndim(slope) == 0 else jnp.asarray(slope)
            inv = 1.0 / math.sqrt(1.0 + s * s) if al.is_const(s) else 1.0 / jnp.sqrt(1.0 + s * s)
            self.slope, self.plane_normal = s, [al.neg(al.mul(s, inv)), 0.0, inv]
        self.blowup_speed = _leaf(system.blowup_speed)
        self.side = float(spec.side)
        self.stop_law = spec.stop_law
        sc = system.self_contact
        self.self_contact = None if sc is None else tuple(
            _leaf(x) for x in (sc.stiffness, sc.damping, sc.friction, sc.velocity_eps))
        self.muscle_map = _leaf(system.muscle_map)
        self.actuator = 1.0  # gain on the applied hinge torques
        if vary and system.variation is not None:
            self._vary(system.variation)

    def _vary(self, v):
        """Apply a :class:`~snakejax.model.variation.ModelVariation`: the ground's springs,
        dampers and friction scaled; the mass as its equivalent, every force but gravity over
        the mass factor (:mod:`snakejax.model.variation`)."""
        nd = max(jnp.ndim(getattr(v, name)) for name in ("stiffness", "damping", "friction", "mass", "torque"))
        if nd > self.batch_ndim:
            raise ValueError(f"the model variation has {nd} batch axes, the state {self.batch_ndim}")
        per = 1.0 / v.mass
        stiff, damp = al.mul(v.stiffness, per), al.mul(v.damping, per)
        self.k, self.kt = al.mul(self.k, stiff), al.mul(self.kt, stiff)
        self.c, self.ct = al.mul(self.c, damp), al.mul(self.ct, damp)
        self.mu = al.mul(self.mu, v.friction)
        self.limit_k, self.limit_c = al.mul(self.limit_k, per), al.mul(self.limit_c, per)
        self.joint_damping = self.joint_damping * per
        if self.self_contact is not None:
            k, c, mu, eps = self.self_contact
            self.self_contact = (al.mul(k, per), al.mul(c, per), mu, eps)
        self.actuator = al.mul(v.torque, per)

    def col(self, x, lead: int = 0):
        """A per-row array ``x`` (n,) shaped (1,)*lead + (n,) + (1,)*batch_ndim, to broadcast
        against ``(…, n, *batch)`` (constant arrays stay numpy, so XLA sees literals)."""
        shape = (1,) * lead + (int(np.shape(x)[0]),) + (1,) * self.batch_ndim
        if isinstance(x, jax.core.Tracer):
            return jnp.reshape(x, shape)
        return np.asarray(x, dtype=self.dtype).reshape(shape)

    def mass_col(self):
        """Segment masses as a (nb, 1, …) column and their total."""
        m = self.mass
        if isinstance(m, jax.Array):
            return jnp.reshape(m, (-1,) + (1,) * self.batch_ndim), jnp.sum(m)
        return np.asarray(m, self.dtype).reshape((-1,) + (1,) * self.batch_ndim), float(np.sum(m))

    def ground(self, x, y):
        """Height (like x) and unit normal (3 scalars) of the terrain at points (x, y)."""
        if self.slope is not None:
            return al.mul(self.slope, x), self.plane_normal
        h, n = self.terrain.ground(x, y)
        return h, list(n)
