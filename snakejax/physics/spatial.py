"""Rotation and spatial-vector algebra (Featherstone's conventions), shape-polymorphic over
trailing axes only; batch with ``vmap``.

Spatial motion vectors are ``[ω; v]`` (angular first), spatial forces ``[n; f]``.  A Plücker
transform from frame A to frame B, where B's axes are ``E @ (A's axes)`` and B's origin sits
at ``r`` in A coordinates, maps motion as ``X = [[E, 0], [-E [r]×, E]]`` and force, from B
back to A, as ``Xᵀ``.  Quaternions are ``(w, x, y, z)`` and rotate body to world.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float


def skew(v: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """Matrix of the cross product: ``skew(a) @ b == cross(a, b)``."""
    x, y, z = v[0], v[1], v[2]
    o = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([o, -z, y]), jnp.stack([z, o, -x]), jnp.stack([-y, x, o])])


def axis_angle_matrix(axis: Float[Array, "3"], angle: Float[Array, ""]) -> Float[Array, "3 3"]:
    """Rodrigues' rotation by ``angle`` about the unit ``axis`` (active, right-handed)."""
    k = skew(axis)
    eye = jnp.eye(3, dtype=k.dtype)
    return eye + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * (k @ k)


def quat_to_matrix(q: Float[Array, "4"]) -> Float[Array, "3 3"]:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
        ]
    )


def quat_mul(a: Float[Array, "4"], b: Float[Array, "4"]) -> Float[Array, "4"]:
    """Hamilton product ``a ⊗ b``."""
    aw, av = a[0], a[1:]
    bw, bv = b[0], b[1:]
    return jnp.concatenate([(aw * bw - av @ bv)[None], aw * bv + bw * av + jnp.cross(av, bv)])


def quat_exp(phi: Float[Array, "3"]) -> Float[Array, "4"]:
    """Unit quaternion of the rotation vector ``phi`` (rotation by |phi| about phi/|phi|).

    Uses the double-``where`` trick so that value and gradient are finite at phi = 0.
    """
    th2 = phi @ phi
    small = th2 < 1e-12
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    half = 0.5 * th
    # sin(θ/2)/θ and cos(θ/2), with their Taylor series near zero.
    s = jnp.where(small, 0.5 - th2 / 48.0, jnp.sin(half) / th)
    c = jnp.where(small, 1.0 - th2 / 8.0, jnp.cos(half))
    return jnp.concatenate([c[None], s * phi])


def quat_normalize(q: Float[Array, "4"]) -> Float[Array, "4"]:
    return q / jnp.sqrt(q @ q)


def motion_cross(v: Float[Array, "6"]) -> Float[Array, "6 6"]:
    """``crm(v)``: spatial motion cross product matrix, ``v ×``."""
    w, u = skew(v[:3]), skew(v[3:])
    z = jnp.zeros_like(w)
    return jnp.block([[w, z], [u, w]])


def force_cross(v: Float[Array, "6"]) -> Float[Array, "6 6"]:
    """``crf(v) = -crm(v)ᵀ``: spatial force cross product, ``v ×*``."""
    return -motion_cross(v).T


def plucker(E: Float[Array, "3 3"], r: Float[Array, "3"]) -> Float[Array, "6 6"]:
    """Motion transform A→B for B = rotate(E) ∘ translate(r) of A."""
    z = jnp.zeros_like(E)
    return jnp.block([[E, z], [-E @ skew(r), E]])


def body_inertia(mass: Float[Array, ""], inertia_com: Float[Array, "3 3"]) -> Float[Array, "6 6"]:
    """Spatial inertia of a rigid body about its centre of mass, in its own frame."""
    z = jnp.zeros_like(inertia_com)
    return jnp.block([[inertia_com, z], [z, mass * jnp.eye(3, dtype=inertia_com.dtype)]])


def spd_solve(A: Float[Array, "n n"], b: Float[Array, " n"]) -> Float[Array, " n"]:
    """Solve ``A x = b`` for a small symmetric positive-definite ``A`` by an unrolled
    Cholesky factorisation ``A = L Lᵀ`` and two triangular substitutions.

    Written as scalar arithmetic over the static size so that, under ``vmap``, every
    candidate runs the same elementwise code: ``jnp.linalg.solve`` (pivoted LU through a
    LAPACK call and XLA's blocked triangular solve) gave different last bits to different
    lanes of one batch, which the chaotic rollout amplifies into different gaits.
    """
    n = A.shape[-1]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = A[j, j] - sum(L[j][k] * L[j][k] for k in range(j))
        L[j][j] = jnp.sqrt(d)
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return jnp.stack(x)
