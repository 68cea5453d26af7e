"""Shard the candidate batch of the engine across devices.

:func:`shard_batch` places every leaf of a batch-last pytree (a
:class:`~snakejax.model.state.State` of batch (B,), torques ``(n, nj, B)``, controllers
transposed to ``(P, B)``...) on a 1-D :class:`jax.sharding.Mesh` over ``jax.devices()``, split along its
**last** axis, padding B up to a multiple of the device count by repeating the last
candidate.  :func:`sharded_simulate` and :func:`sharded_rollout` run
:func:`snakejax.physics.simulate.simulate` / :func:`snakejax.task.objective.rollout` under ``jax.jit``
on the sharded arrays; since every operation of the engine is elementwise per candidate,
XLA partitions the step without any communication, and results equal the unsharded
run's: bit-identical when both the batch and the per-device batch are whole multiples of
the SIMD width (e.g. 16 lanes on 2 devices), otherwise to rounding (~1e-14 in float64:
XLA:CPU's remainder loop for a partial vector rounds some operations differently).

On one CPU host, ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` (set before jax is
imported) makes N host devices, one thread each, which is how the SoA engine uses several
cores (a single XLA:CPU program runs its elementwise loops on one thread).

Multi-host use (several processes or machines) is :mod:`snakejax.engine.distributed`, not a
global mesh: each process scores its own contiguous share of the batch on its own devices
(``jax.local_devices()``, sharded as above) and the processes exchange the raw results
through the ``jax.distributed`` key-value store, so no array spans processes and CPU
cross-process collectives (gloo) are not needed.  (After ``jax.distributed.initialize``,
``jax.devices()`` lists every process's devices, so :func:`batch_mesh` defaults to this
process's, ``jax.local_devices()``, the same list in a single process.)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ..model.state import State
from ..physics import algebra as al
from ..physics.simulate import simulate
from ..task.objective import rollout

AXIS = "batch"


def batch_mesh(devices=None) -> Mesh:
    """A 1-D mesh named ``"batch"`` over ``devices`` (default: this process's, ``jax.local_devices()``)."""
    devices = jax.local_devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("batch_mesh: no devices")
    return Mesh(np.asarray(devices), (AXIS,))


def padded_size(batch: int, n_devices: int) -> int:
    """Smallest multiple of ``n_devices`` that is >= ``batch``."""
    if batch < 1 or n_devices < 1:
        raise ValueError(f"batch and n_devices must be positive, got {batch}, {n_devices}")
    return -(-batch // n_devices) * n_devices


def pad_last(tree, size: int):
    """Pad every array leaf's last axis to ``size`` by repeating its last entry."""

    def pad(x):
        x = jnp.asarray(x)
        extra = size - x.shape[-1]
        if extra < 0:
            raise ValueError(f"pad_last: leaf has last axis {x.shape[-1]} > {size}")
        if extra == 0:
            return x
        return jnp.concatenate([x, jnp.repeat(x[..., -1:], extra, axis=-1)], axis=-1)

    return jax.tree_util.tree_map(pad, tree)


def shard_batch(tree, mesh: Mesh | None = None):
    """Pad and place a batch-last pytree on ``mesh``, split along the last axis.

    Returns ``(sharded_tree, batch)`` with the original batch size for :func:`unpad`.
    """
    mesh = batch_mesh() if mesh is None else mesh
    leaves = jax.tree_util.tree_leaves(tree)
    if not leaves:
        raise ValueError("shard_batch: empty pytree")
    B = int(jnp.shape(leaves[0])[-1])
    for x in leaves:
        if jnp.ndim(x) < 1 or jnp.shape(x)[-1] != B:
            raise ValueError(f"shard_batch: every leaf needs the batch B={B} as its last axis, got {jnp.shape(x)}")
    size = padded_size(B, mesh.devices.size)
    padded = pad_last(tree, size)

    def put(x):
        spec = PartitionSpec(*([None] * (x.ndim - 1) + [AXIS]))
        return jax.device_put(x, NamedSharding(mesh, spec))

    return jax.tree_util.tree_map(put, padded), B


def unpad(tree, batch: int):
    """Drop padded candidates: keep the first ``batch`` entries of every leaf's last axis
    (scalar leaves, e.g. a torque-array step counter, pass through)."""
    return jax.tree_util.tree_map(lambda x: x[..., :batch] if jnp.ndim(x) else x, tree)


def _n_shards(mesh: Mesh | None) -> int:
    return len(jax.local_devices()) if mesh is None else int(mesh.size)


def sharded_simulate(system, state: State, torques, dt, n_steps: int, mesh: Mesh | None = None, **kw):
    """:func:`snakejax.simulate` of a (B,) batch with torques (n_steps, nj, B), sharded over ``mesh``.

    Returns the :class:`~snakejax.physics.simulate.Trajectory` with the padding removed.
    """
    (s, tq), B = shard_batch((state, jnp.asarray(torques, system.dtype)), mesh)
    fm = al.fast_math_safe(s.batch_shape[-1], _n_shards(mesh))
    fn = al.jit(lambda s, tq: simulate(system, s, tq, dt, n_steps, **kw), fast_math=fm)
    return unpad(fn(s, tq), B)


def sharded_rollout(system, thetas, dt, n_steps: int, mesh: Mesh | None = None, **kw):
    """:func:`snakejax.rollout` for thetas (B, n_params), candidates sharded over ``mesh``.

    Returns the :class:`~snakejax.task.objective.Outcome` with (B,) fields.
    """
    th_t, B = shard_batch(jnp.asarray(thetas, system.dtype).T, mesh)
    fm = al.fast_math_safe(th_t.shape[-1], _n_shards(mesh))
    fn = al.jit(lambda th: rollout(system, th.T, dt, n_steps, **kw), fast_math=fm)
    return unpad(fn(th_t), B)
