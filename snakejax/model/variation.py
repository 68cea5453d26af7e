"""Model variations: per-candidate factors on the physical model, and the ranges they are drawn from.

A :class:`ModelVariation` multiplies five properties of the model, each factor a scalar or
one per candidate (``(*batch)``, batch last like every leaf):

* ``stiffness`` — the ground's normal and tangential contact springs (``k``, ``k_t``);
* ``damping`` — the ground's normal and tangential contact dampers (``c``, ``c_t``);
* ``friction`` — the ground's Coulomb coefficient ``μ``;
* ``mass`` — every segment's mass and inertia;
* ``torque`` — every actuator torque (the march controller's and the pause's).

The segment mass enters as its exact equivalent: scaling every mass and inertia by ``m``
(gravity unchanged) gives the same accelerations as dividing every force but gravity by
``m`` — contact (ground and segment–segment, normal and tangential), joint damping, the joint
stops and the actuators — since ``(m M) q̈ = m G + F`` is ``M q̈ = G + F / m``.  The friction
cone is a ratio of forces and is unchanged by it.  So a variation changes only scalar force
constants of :class:`~snakejax.physics.params.Params`, which the fused kernel takes as lane
inputs: any factors, per candidate, without a rebuild.  A system without a variation (``System.variation`` None) is the model itself; factors of
exactly one change no bit.

:class:`ModelRanges` draws variations: the stiffness log-uniformly in its range, the damping
as ``sqrt(stiffness factor)`` (the damping ratio of the default law kept) times a uniform
factor, friction, mass and torque uniformly.  :data:`SHIPPED_RANGES` is what
``snakejax train --model-ranges shipped`` trains on; :data:`NO_RANGES` draws the nominal
model only.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

VARIATION_FIELDS = ("stiffness", "damping", "friction", "mass", "torque")
"""The factors of a :class:`ModelVariation`, in the order of its array form (..., 5)."""


class ModelVariation(eqx.Module):
    """Factors on the model (module doc), each ``()`` or ``(*batch)``; all ones is the model itself."""

    stiffness: Float[Array, " *batch"]
    damping: Float[Array, " *batch"]
    friction: Float[Array, " *batch"]
    mass: Float[Array, " *batch"]
    torque: Float[Array, " *batch"]

    def __init__(self, stiffness=1.0, damping=1.0, friction=1.0, mass=1.0, torque=1.0):
        vals = dict(stiffness=stiffness, damping=damping, friction=friction, mass=mass, torque=torque)
        for name, v in vals.items():
            if isinstance(v, (int, float, np.ndarray, np.generic, list, tuple)):
                a = np.asarray(v, dtype=float)
                may_be_zero = name in ("friction", "damping")
                if not np.all(np.isfinite(a)) or np.any(a < 0) or (not may_be_zero and np.any(a == 0)):
                    raise ValueError(f"ModelVariation.{name} must be finite and {'>= 0' if may_be_zero else '> 0'}, "
                                     f"got {v!r}")
        f = jnp.result_type(float)
        for name, v in vals.items():  # a floating array keeps its dtype (a model's leaves share one)
            floating = hasattr(v, "dtype") and jnp.issubdtype(v.dtype, jnp.floating) and not isinstance(v, np.ndarray)
            setattr(self, name, jnp.asarray(v) if floating else jnp.asarray(v, f))

    @classmethod
    def from_array(cls, factors) -> ModelVariation:
        """From an array ``(..., 5)`` of factors in :data:`VARIATION_FIELDS` order (the batch
        axes become the leaves' shape)."""
        a = np.asarray(factors, dtype=float)
        if a.ndim < 1 or a.shape[-1] != len(VARIATION_FIELDS):
            raise ValueError(f"model variation factors must have shape (..., {len(VARIATION_FIELDS)}) "
                             f"({', '.join(VARIATION_FIELDS)}), got {a.shape}")
        return cls(*(a[..., i] for i in range(len(VARIATION_FIELDS))))

    def as_array(self) -> np.ndarray:
        """The factors as ``(*batch, 5)`` (numpy, float64)."""
        leaves = np.broadcast_arrays(*(np.asarray(getattr(self, n), float) for n in VARIATION_FIELDS))
        return np.stack(leaves, axis=-1)


def check_factors(factors, n: int) -> np.ndarray:
    """``factors`` as a (n, 5) float64 array (one row per candidate; a (5,) row is repeated),
    refusing a wrong shape or a factor out of range with one line."""
    if isinstance(factors, ModelVariation):
        factors = factors.as_array()
    a = np.asarray(factors, dtype=float)
    if a.ndim == 1:
        a = np.broadcast_to(a, (n, a.shape[0]))
    if a.shape != (n, len(VARIATION_FIELDS)):
        raise ValueError(f"variation must have shape ({n}, {len(VARIATION_FIELDS)}) (one row of factors "
                         f"{', '.join(VARIATION_FIELDS)} per candidate) or ({len(VARIATION_FIELDS)},), got {a.shape}")
    ModelVariation.from_array(a)  # range checks
    return np.ascontiguousarray(a)


@dataclasses.dataclass(frozen=True)
class ModelRanges:
    """Ranges ``(lo, hi)`` of each factor of a :class:`ModelVariation`.

    ``stiffness`` is drawn log-uniformly; ``damping`` is a factor on ``sqrt(stiffness
    factor)`` (1 keeps the default damping ratio); the others are uniform.  ``(1, 1)`` keeps a
    property at its model value.  Written as text ``"stiffness=0.03:1,torque=0.8:1.2"``
    (:meth:`parse`, :meth:`text`), unnamed factors at 1.
    """

    stiffness: tuple[float, float] = (1.0, 1.0)
    damping: tuple[float, float] = (1.0, 1.0)
    friction: tuple[float, float] = (1.0, 1.0)
    mass: tuple[float, float] = (1.0, 1.0)
    torque: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self):
        for name in VARIATION_FIELDS:
            r = getattr(self, name)
            try:
                lo, hi = (float(x) for x in r)
            except (TypeError, ValueError):
                raise ValueError(f"model range {name} must be a pair (lo, hi), got {r!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise ValueError(f"model range {name} must be finite with lo <= hi, got {lo:g}:{hi:g}")
            positive = name not in ("friction", "damping")
            if (positive and lo <= 0) or lo < 0:
                raise ValueError(f"model range {name} must be {'> 0' if positive else '>= 0'}, got {lo:g}:{hi:g}")
            object.__setattr__(self, name, (lo, hi))

    @property
    def is_nominal(self) -> bool:
        return all(getattr(self, n) == (1.0, 1.0) for n in VARIATION_FIELDS)

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` variations as an (n, 5) array of factors (:meth:`ModelVariation.from_array`)."""
        u = rng.random((n, len(VARIATION_FIELDS)))
        out = np.empty_like(u)
        for i, name in enumerate(VARIATION_FIELDS):
            lo, hi = getattr(self, name)
            if name == "stiffness":
                out[:, i] = np.exp(np.log(lo) + u[:, i] * (np.log(hi) - np.log(lo)))
            else:
                out[:, i] = lo + u[:, i] * (hi - lo)
        out[:, 1] *= np.sqrt(out[:, 0])  # damping: the default damping ratio times its factor
        return out

    def text(self) -> str:
        """The ranges as ``name=lo:hi,…`` (nominal factors left out; ``"none"`` when all are)."""
        parts = [f"{n}={lo:g}:{hi:g}" for n in VARIATION_FIELDS for lo, hi in [getattr(self, n)] if (lo, hi) != (1, 1)]
        return ",".join(parts) or "none"

    @classmethod
    def parse(cls, text: str) -> ModelRanges:
        """``"none"``, ``"shipped"`` or ``"name=lo:hi,…"`` (``name=v`` fixes a factor at v)."""
        if not isinstance(text, str):
            raise ValueError(f"model ranges must be text like 'stiffness=0.03:1,torque=0.8:1.2', got {text!r}")
        t = text.strip()
        if t in NAMED_RANGES:
            return NAMED_RANGES[t]
        kw = {}
        for part in t.split(","):
            name, sep, rng = part.partition("=")
            name = name.strip()
            if not sep or name not in VARIATION_FIELDS:
                raise ValueError(f"model ranges: {part.strip()!r} is not name=lo:hi with name one of "
                                 f"{', '.join(VARIATION_FIELDS)} (or one of {', '.join(NAMED_RANGES)})")
            if name in kw:
                raise ValueError(f"model ranges: {name} is given twice")
            lo, _, hi = rng.partition(":")
            try:
                kw[name] = (float(lo), float(hi if hi else lo))
            except ValueError:
                raise ValueError(f"model ranges: {part.strip()!r} needs numbers, as {name}=0.8:1.2") from None
        return cls(**kw)


NO_RANGES = ModelRanges()
"""The nominal model only."""

SHIPPED_RANGES = ModelRanges(stiffness=(0.02, 1.0), damping=(0.5, 1.5), friction=(0.7, 1.3), mass=(0.8, 1.2),
                             torque=(0.8, 1.2))
"""The ranges the shipped robust gaits are trained on: ground from 2 % of the default
stiffness (about as soft as MuJoCo's default contact) to the default, damping ratio ±50 %,
friction, mass and motor strength ±20–30 %."""

NAMED_RANGES = {"none": NO_RANGES, "shipped": SHIPPED_RANGES}
