"""The traced physical model: :class:`ContactParams` and :class:`System`.

``System`` is an ``eqx.Module`` whose array leaves (masses, inertias, joint frames, damping,
limits, contact constants, gravity, terrain) can be vmapped over; its ``spec`` is static.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .spec import WormSpec
from .terrain import Plane, Terrain
from .variation import ModelVariation

FRICTION_MODELS = ("anchor", "velocity")


def _check_constants(owner: str, vals: dict) -> None:
    """Concrete contact constants must be finite and ≥ 0; ``stiffness`` and ``velocity_eps`` > 0."""
    for name, v in vals.items():
        if isinstance(v, (int, float, np.ndarray, np.generic)):
            a = np.asarray(v, dtype=float)
            if not np.all(np.isfinite(a)) or np.any(a < 0):
                raise ValueError(f"{owner}.{name} must be finite and >= 0, got {v!r}")
            if name in ("stiffness", "velocity_eps") and np.any(a <= 0):
                raise ValueError(f"{owner}.{name} must be > 0, got {v!r}")


class ContactParams(eqx.Module):
    """Penalty ground contact, per contact point.

    Normal force (never pulls): ``f_n = max(0, k·d − c·ḋ_n)`` for penetration depth d > 0,
    where ḋ_n is the point's outward normal velocity with sign so that approaching the ground
    increases the force.

    Friction, Coulomb with coefficient ``mu`` regularised one of two ways (``friction_model``):

    * ``"anchor"`` (default): an elasto-plastic spring.  Each touching point is tied to an
      anchor on the ground by a tangential spring-damper (``tangential_stiffness``,
      ``tangential_damping``); the force is clipped to the cone ``|f_t| ≤ μ f_n`` and, while
      clipped, the anchor slides along so the spring stays at the cone.  It has true static
      friction (no creep on a slope below atan μ) and is stable at the normal spring's dt.
    * ``"velocity"``: ``f_t = −μ f_n v_t / sqrt(|v_t|² + ε²)`` with ``ε = velocity_eps``, smooth
      in the state (kinder to gradients) but it creeps on a slope s at ε·s/sqrt(1 − s²) (for
      μ = 1), and its stiffness μ f_n / ε limits the stable dt: below ε ≈ 3–9 dt the creep
      hits a dt-dependent floor (≈0.01 side/s at dt = 2 ms).

    Defaults (k = 5e3 per point, c = 35.4 = 0.5·sqrt(k·m) for a unit cube on four corner
    springs, tangential spring = normal spring) come from ``experiments/contact_study.py``:
    the stiffest k that, at dt = 2 ms, keeps rest penetration < 1% of the side, settles,
    never creeps on a slope below atan μ, follows a 1-s gait path within 5% of dt = 0.25 ms,
    and is still stable at twice that dt.  Dynamic penetration under strong gaits is larger
    (≈6% of the side for a 25-unit travelling wave).
    """

    stiffness: Float[Array, ""]
    damping: Float[Array, ""]
    friction: Float[Array, ""]
    tangential_stiffness: Float[Array, ""]
    tangential_damping: Float[Array, ""]
    velocity_eps: Float[Array, ""]
    friction_model: str = eqx.field(static=True)

    def __init__(
        self,
        stiffness=5.0e3,
        damping=35.4,
        friction=1.0,
        tangential_stiffness=None,
        tangential_damping=None,
        velocity_eps=0.01,
        friction_model="anchor",
    ):
        if friction_model not in FRICTION_MODELS:
            raise ValueError(f"ContactParams.friction_model must be one of {FRICTION_MODELS}, got {friction_model!r}")
        if tangential_stiffness is None:
            tangential_stiffness = stiffness
        if tangential_damping is None:
            tangential_damping = damping
        vals = dict(
            stiffness=stiffness,
            damping=damping,
            friction=friction,
            tangential_stiffness=tangential_stiffness,
            tangential_damping=tangential_damping,
            velocity_eps=velocity_eps,
        )
        _check_constants("ContactParams", vals)
        f = jnp.result_type(float)
        self.stiffness = jnp.asarray(stiffness, f)
        self.damping = jnp.asarray(damping, f)
        self.friction = jnp.asarray(friction, f)
        self.tangential_stiffness = jnp.asarray(tangential_stiffness, f)
        self.tangential_damping = jnp.asarray(tangential_damping, f)
        self.velocity_eps = jnp.asarray(velocity_eps, f)
        self.friction_model = friction_model


class SelfContact(eqx.Module):
    """Penalty contact between non-adjacent segments (:mod:`snakejax.physics.collision`).

    Per contact point of depth d > 0 with relative normal velocity v_n (B relative to A along
    the normal from A to B): ``f_n = max(0, k d − c v_n)``; friction is Coulomb regularised by
    velocity, ``f_t = −μ f_n v_t / sqrt(|v_t|² + ε²)``.  A face pressed on a face carries four
    points, as a face on the ground carries its four corners.  The default spring is twenty
    times the ground's, so the segments of the fastest gaits, thrown into loops, stay within 5 %
    of a side of each other; the damping keeps the ground's ratio ``c = 0.5 sqrt(k m)`` (unit
    mass); the friction coefficient is the ground's.  Stable at dt ≤ 1 ms.
    """

    stiffness: Float[Array, ""]
    damping: Float[Array, ""]
    friction: Float[Array, ""]
    velocity_eps: Float[Array, ""]

    def __init__(self, stiffness=1.0e5, damping=158.0, friction=1.0, velocity_eps=0.01):
        vals = dict(stiffness=stiffness, damping=damping, friction=friction, velocity_eps=velocity_eps)
        _check_constants("SelfContact", vals)
        f = jnp.result_type(float)
        self.stiffness = jnp.asarray(stiffness, f)
        self.damping = jnp.asarray(damping, f)
        self.friction = jnp.asarray(friction, f)
        self.velocity_eps = jnp.asarray(velocity_eps, f)


class System(eqx.Module):
    """Everything the integrator needs besides the state.  Build with :func:`make_system`.

    Shapes: ``nb`` bodies (segments), ``nj = nb − 1`` joints, ``P`` contact points per body,
    ``nm`` muscles.
    """

    spec: WormSpec = eqx.field(static=True)
    mass: Float[Array, " nb"]
    inertia: Float[Array, "nb 3 3"]  # about the COM, body frame
    joint_axis: Float[Array, "nj 3"]  # unit axis, parent (= child at zero angle) frame
    joint_parent_point: Float[Array, "nj 3"]  # hinge point in the parent body frame
    joint_child_point: Float[Array, "nj 3"]  # hinge point in the child body frame
    joint_damping: Float[Array, " nj"]
    joint_lower: Float[Array, " nj"]
    joint_upper: Float[Array, " nj"]
    limit_stiffness: Float[Array, ""]
    limit_damping: Float[Array, ""]
    contact_points: Float[Array, "P 3"]
    muscle_map: Float[Array, "nj nm"]
    gravity: Float[Array, "3"]
    contact: ContactParams
    terrain: Terrain
    blowup_speed: Float[Array, ""]
    self_contact: SelfContact | None = None  # None: segments pass through each other
    variation: ModelVariation | None = None  # None: the model itself (:mod:`.variation`)

    @property
    def dtype(self):
        return self.mass.dtype


def make_system(
    spec: WormSpec | None = None,
    contact: ContactParams | None = None,
    terrain: Terrain | None = None,
    gravity: float | tuple[float, float, float] = 9.81,
    blowup_speed: float = 200.0,
    dtype=None,
    self_contact: SelfContact | None = None,
    variation: ModelVariation | None = None,
) -> System:
    """Build the traced model for ``spec``.

    Args:
        spec: the static worm description (default: the original's 10-segment worm).
        contact: ground-contact constants (default :class:`ContactParams`).
        terrain: ground (default: flat :class:`Plane`).
        gravity: magnitude along −z, or a full 3-vector (length/s²).
        blowup_speed: any generalized velocity beyond this (length/s or rad/s) marks the
            simulation as blown up.
        dtype: float dtype of every leaf (default: JAX's default float).
        self_contact: the segment–segment contact law (default :class:`SelfContact` when
            ``spec.self_collision``; ignored, and no self-contact, when it is off).
        variation: factors on stiffness, damping, friction, mass and torque, scalars or one
            per candidate (:class:`~snakejax.model.variation.ModelVariation`; default: none).
    """
    spec = WormSpec() if spec is None else spec
    contact = ContactParams() if contact is None else contact
    terrain = Plane(0.0) if terrain is None else terrain
    f = jnp.result_type(float) if dtype is None else jnp.dtype(dtype)
    nb, nj, a = spec.n_segments, spec.n_joints, spec.side
    g = np.asarray(gravity, dtype=float)
    if g.ndim == 0:
        g = np.array([0.0, 0.0, -float(g)])
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ValueError(f"gravity must be a finite scalar or 3-vector, got {gravity!r}")
    if not (math.isfinite(blowup_speed) and blowup_speed > 0):
        raise ValueError(f"blowup_speed must be positive, got {blowup_speed!r}")
    i_cube = spec.mass * a * a / 6.0
    h = spec.hinge_height
    cast = lambda x: jnp.asarray(x, dtype=f)  # noqa: E731
    return System(
        spec=spec,
        mass=cast(np.full(nb, spec.mass)),
        inertia=cast(np.tile(np.eye(3) * i_cube, (nb, 1, 1))),
        joint_axis=cast(np.asarray(spec.joint_axes)),
        joint_parent_point=cast(np.tile([a / 2, 0.0, h], (nj, 1))),
        joint_child_point=cast(np.tile([-a / 2, 0.0, h], (nj, 1))),
        joint_damping=cast(np.full(nj, spec.joint_damping)),
        joint_lower=cast(np.full(nj, -spec.joint_limit)),
        joint_upper=cast(np.full(nj, spec.joint_limit)),
        limit_stiffness=cast(spec.limit_stiffness),
        limit_damping=cast(spec.limit_damping),
        contact_points=cast(spec.contact_points()),
        muscle_map=cast(spec.muscle_matrix()),
        gravity=cast(g),
        contact=jax_tree_cast(contact, f),
        terrain=jax_tree_cast(terrain, f),
        blowup_speed=cast(blowup_speed),
        self_contact=(jax_tree_cast(SelfContact() if self_contact is None else self_contact, f)
                      if spec.self_collision and nb > 2 else None),
        variation=None if variation is None else jax_tree_cast(variation, f),
    )


def jax_tree_cast(tree, dtype):
    """Cast every floating array leaf of ``tree`` to ``dtype``."""
    import jax

    def c(x):
        if eqx.is_array(x) and jnp.issubdtype(x.dtype, jnp.floating):
            return x.astype(dtype)
        return x

    return jax.tree_util.tree_map(c, tree)
