"""The :class:`~snakejax.model.system.System` a batch is scored on: the worm's concrete model
with its ground (contact law, terrain) and model variation as traced leaves.

:func:`ground_system` folds the worm's own leaves (masses, inertias, hinge points, muscle map)
into the compiled step and leaves only the ground and the per-candidate model factors traced,
so changing them recompiles nothing; :func:`evaluate_one` scores one candidate under your own
``vmap`` (over slope, friction, dt).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import ArrayLike, Float

from ..control.controller import ControllerLayout
from ..model.spec import WormSpec
from ..model.system import ContactParams, System, jax_tree_cast, make_system
from ..model.terrain import Plane, Terrain
from ..model.variation import VARIATION_FIELDS, ModelVariation
from ..task.objective import ObjectiveConfig, Outcome, rollout


def evaluate_one(
    theta: Float[ArrayLike, " P"],
    slope: Float[ArrayLike, ""],
    contact: ContactParams,
    dt: Float[ArrayLike, ""],
    *,
    spec: WormSpec,
    layout: ControllerLayout,
    config: ObjectiveConfig,
    n_steps: int,
    dtype,
) -> Outcome:
    """Score one candidate on a plane of ``slope`` with ``contact`` (all traceable).

    Builds the :class:`~snakejax.model.system.System` inside, so ``vmap`` over ``slope``, the
    contact leaves (e.g. friction) and ``dt`` works; keyword arguments are static.
    """
    return rollout(ground_system(spec, contact, slope, dtype), theta, dt, n_steps, layout=layout, config=config)


@functools.lru_cache(maxsize=16)
def _spec_system(spec: WormSpec, dtype: str) -> System:
    with jax.ensure_compile_time_eval():  # concrete even when first asked for inside a trace
        return make_system(spec, dtype=dtype)


def ground_system(spec: WormSpec, contact: ContactParams, terrain, dtype, factors=None) -> System:
    """The :class:`System` of ``spec`` on ``terrain`` (a :class:`Terrain`, or a slope ratio for
    a :class:`Plane`) with ``contact``.

    The worm's own leaves (masses, inertias, hinge points, muscle map) stay concrete even
    inside ``jit``, so :class:`~snakejax.physics.params.Params` folds them into the step;
    only the ground (``contact``, the terrain's leaves) and the model ``factors`` (``(*batch,
    5)``, :class:`~snakejax.model.variation.ModelVariation` order; None: the model itself) are
    traced, so changing them does not recompile.
    """
    base = _spec_system(spec, jnp.dtype(dtype).name)
    terrain = terrain if isinstance(terrain, Terrain) else Plane(terrain)
    ground = jax_tree_cast((contact, terrain), base.dtype)
    system = eqx.tree_at(lambda s: (s.contact, s.terrain), base, ground)
    if factors is None:
        return system
    variation = ModelVariation(*(jnp.asarray(factors[..., i], base.dtype) for i in range(len(VARIATION_FIELDS))))
    return eqx.tree_at(lambda s: s.variation, system, variation, is_leaf=lambda x: x is None)
