"""Forward dynamics of the floating chain: Featherstone's articulated-body algorithm.

Exact rigid-body dynamics in O(n): given joint torques and external body wrenches it returns
the base spatial acceleration (base frame) and the hinge accelerations.  Unrolled over the
static number of joints.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..model.system import System
from . import spatial
from .kinematics import Kinematics


def passive_torques(system: System, q: Float[Array, " nj"], qd: Float[Array, " nj"]) -> Float[Array, " nj"]:
    """Joint damping plus the joint-limit penalty ``−k·overshoot − c·q̇`` while beyond a limit."""
    over = jnp.maximum(q - system.joint_upper, 0.0)
    under = jnp.maximum(system.joint_lower - q, 0.0)
    beyond = (over > 0) | (under > 0)
    limit = -system.limit_stiffness * (over - under) - jnp.where(beyond, system.limit_damping * qd, 0.0)
    return limit - system.joint_damping * qd


def gravity_wrenches(system: System, kin: Kinematics) -> Float[Array, "nb 6"]:
    """Weight of each body as a body-frame wrench about its COM (no moment)."""
    f = system.mass[:, None] * jnp.einsum("bji,j->bi", kin.R, system.gravity)
    return jnp.concatenate([jnp.zeros_like(f), f], axis=-1)


def forward_dynamics(
    system: System,
    kin: Kinematics,
    qd: Float[Array, " nj"],
    tau: Float[Array, " nj"],
    f_ext: Float[Array, "nb 6"],
) -> tuple[Float[Array, "6"], Float[Array, " nj"]]:
    """Articulated-body algorithm with a floating base.

    Args:
        kin: forward kinematics (transforms, motion subspaces, body velocities).
        qd: hinge rates (nj,).
        tau: total hinge torques (nj,).
        f_ext: external wrenches on each body, body frame, about the COM (nb, 6).

    Returns:
        ``(a0, qdd)``: base spatial acceleration in base coordinates (its time derivative of
        ``State.vel``) and hinge accelerations.
    """
    nb, nj = system.spec.n_segments, system.spec.n_joints
    IA, pA = [], []
    for i in range(nb):
        I = spatial.body_inertia(system.mass[i], system.inertia[i])
        v = kin.v[i]
        IA.append(I)
        pA.append(spatial.force_cross(v) @ (I @ v) - f_ext[i])
    c = [spatial.motion_cross(kin.v[j + 1]) @ (kin.S[j] * qd[j]) for j in range(nj)]
    U, D, u = [None] * nj, [None] * nj, [None] * nj
    for j in reversed(range(nj)):
        i, S, X = j + 1, kin.S[j], kin.X[j]
        U[j] = IA[i] @ S
        D[j] = S @ U[j]
        u[j] = tau[j] - S @ pA[i]
        Ia = IA[i] - jnp.outer(U[j], U[j]) / D[j]
        pa = pA[i] + Ia @ c[j] + U[j] * (u[j] / D[j])
        IA[j] = IA[j] + X.T @ Ia @ X
        pA[j] = pA[j] + X.T @ pa
    a0 = -spatial.spd_solve(IA[0], pA[0])  # IA[0] is the (SPD) articulated inertia of the whole worm
    a, qdd = a0, []
    for j in range(nj):
        ap = kin.X[j] @ a + c[j]
        qj = (u[j] - U[j] @ ap) / D[j]
        a = ap + kin.S[j] * qj
        qdd.append(qj)
    return a0, jnp.stack(qdd)
