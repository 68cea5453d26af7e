"""Forward kinematics of the floating chain: world poses and body-frame spatial velocities."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..model.system import System
from . import spatial


class Kinematics(eqx.Module):
    """Per-body kinematic quantities for one state.

    Attributes:
        R: (nb, 3, 3) body → world rotations.
        p: (nb, 3) world COM positions.
        v: (nb, 6) spatial velocities ``[ω; v_com]`` in each body's own frame.
        X: (nj, 6, 6) motion transforms from parent to child coordinates.
        S: (nj, 6) joint motion subspaces in child coordinates.
    """

    R: Float[Array, "nb 3 3"]
    p: Float[Array, "nb 3"]
    v: Float[Array, "nb 6"]
    X: Float[Array, "nj 6 6"]
    S: Float[Array, "nj 6"]


def forward_kinematics(system: System, state) -> Kinematics:
    """Walk the chain from the base outwards (unrolled over the static joint count).

    Child pose in parent coordinates: rotation ``E_pc = Rot(u, q)`` and origin
    ``o = r_p − E_pc r_c`` (hinge point r_p in the parent frame, r_c in the child frame), so
    the motion transform is ``X = plucker(E_pcᵀ, o)`` and the motion subspace of the hinge in
    child coordinates is ``S = [u; r_c × u]``.
    """
    R0 = spatial.quat_to_matrix(state.quat)
    Rs, ps, vs, Xs, Ss = [R0], [state.pos], [state.vel], [], []
    for j in range(system.spec.n_joints):
        u = system.joint_axis[j]
        rp, rc = system.joint_parent_point[j], system.joint_child_point[j]
        E_pc = spatial.axis_angle_matrix(u, state.q[j])
        o = rp - E_pc @ rc
        X = spatial.plucker(E_pc.T, o)
        S = jnp.concatenate([u, jnp.cross(rc, u)])
        R_parent = Rs[-1]
        Rs.append(R_parent @ E_pc)
        ps.append(ps[-1] + R_parent @ o)
        vs.append(X @ vs[-1] + S * state.qd[j])
        Xs.append(X)
        Ss.append(S)
    return Kinematics(R=jnp.stack(Rs), p=jnp.stack(ps), v=jnp.stack(vs), X=jnp.stack(Xs), S=jnp.stack(Ss))


def point_positions(system: System, kin: Kinematics) -> Float[Array, "nb P 3"]:
    """World positions of every contact point."""
    return kin.p[:, None, :] + jnp.einsum("bij,pj->bpi", kin.R, system.contact_points)


def point_velocities(system: System, kin: Kinematics) -> Float[Array, "nb P 3"]:
    """World velocities of every contact point: ``R (v + ω × r)``."""
    w, v = kin.v[:, :3], kin.v[:, 3:]
    r = system.contact_points
    local = v[:, None, :] + jnp.cross(w[:, None, :], r[None, :, :])
    return jnp.einsum("bij,bpj->bpi", kin.R, local)


def world_com_velocities(kin: Kinematics) -> Float[Array, "nb 3"]:
    """World-frame COM velocity of every body."""
    return jnp.einsum("bij,bj->bi", kin.R, kin.v[:, 3:])
