"""The JAX engine's batch: fixed chunks through one compiled program per static configuration.

:func:`compiled_evaluator` is the jitted chunk evaluator (cached by spec, layout, objective, step
count, dtype, fast math); a chunk's candidates are split over this process's devices where it
has several.  :data:`CHUNKS` are the chunk sizes :func:`default_chunk` picks from;
:func:`use_fast_math` says where the fast-math compile keeps every lane bit-identical.
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from ..control.controller import ControllerLayout
from ..model.spec import WormSpec
from ..model.terrain import Plane
from ..physics import algebra as al
from ..task.objective import ObjectiveConfig, rollout
from .ground import ground_system

CHUNKS = (64, 256, 1024)
"""Chunk sizes :func:`evaluate` picks from: the smallest that holds the batch (per device),
else the largest.  Large chunks amortise XLA:CPU's per-kernel cost; every size is a
multiple of :data:`snakejax.physics.algebra.FAST_MATH_LANES`."""


def default_chunk(batch: int | None = None, n_devices: int = 1) -> int:
    """The chunk :func:`evaluate` uses for ``batch`` candidates (a multiple of ``n_devices``)."""
    per = -(-int(1 if batch is None else batch) // n_devices)
    return n_devices * next((c for c in CHUNKS if c >= per), CHUNKS[-1])


def chunk_fn(spec, layout, config, n_steps, dtype, record_every=None):
    def batch(thetas, seeds, factors, terrain, contact, dt):
        # A seeded terrain (Bumps) gets one field per lane; others ignore the seeds.
        system = ground_system(spec, contact, terrain.reseeded(seeds) if terrain.seeded else terrain, dtype, factors)
        return rollout(system, thetas, dt, n_steps, layout=layout, config=config, record_every=record_every)

    return batch


def jit_sharded(fn, fast_math):
    devices = jax.local_devices()  # this process's: in a multi-process run jax.devices() holds all
    if len(devices) > 1:
        # Several devices (e.g. XLA_FLAGS=--xla_force_host_platform_device_count=2, one per
        # core): split each chunk's candidates over them.  Every op is per candidate, so XLA
        # partitions the rollout without communication and the bits do not change.
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        mesh = Mesh(np.asarray(devices), ("batch",))
        rep = NamedSharding(mesh, PartitionSpec())
        shardings = (NamedSharding(mesh, PartitionSpec("batch", None)), NamedSharding(mesh, PartitionSpec("batch")),
                     NamedSharding(mesh, PartitionSpec("batch", None)), rep, rep, rep)
        return al.jit(fn, fast_math=fast_math, in_shardings=shardings)
    return al.jit(fn, fast_math=fast_math)


@functools.lru_cache(maxsize=32)
def compiled_evaluator(
    spec: WormSpec,
    layout: ControllerLayout,
    config: ObjectiveConfig,
    n_steps: int,
    dtype: str,
    fast_math: bool = True,
):
    """The jitted chunk evaluator for one static configuration (cached).

    ``fast_math`` compiles with :data:`snakejax.physics.algebra.FAST_MATH_OPTIONS`;
    :func:`evaluate` turns it off for chunks that are not a multiple of
    :data:`~snakejax.physics.algebra.FAST_MATH_LANES` per device.

    Returns:
        ``fn(thetas (C, P), seeds (C,) uint32, factors (C, 5) or None, terrain, contact, dt)
        -> Outcome`` with (C,) leaves (``seeds`` pick each lane's field of a seeded terrain;
        others ignore them; ``factors`` are each lane's model variation, None the model itself).
    """
    return jit_sharded(chunk_fn(spec, layout, config, n_steps, dtype), fast_math)


def use_fast_math(chunk_size, terrain=None):
    # Measured: on a non-plane terrain the fast-math program lets lanes 8-15 of a chunk round
    # differently (XLA:CPU fuses the terrain into the contact loops differently), so those
    # compile plain and every lane stays bit-identical.
    plane = terrain is None or isinstance(terrain, Plane)
    return plane and al.fast_math_safe(chunk_size, len(jax.local_devices()))
