"""Diagnostics of chaos: how fast do the worm's derivatives grow with the horizon?

* :func:`tangent_records` — march with a controller from the straight pose and push K
  tangent directions of the parameters along (``jax.jvp``, primal computed once): the
  centre-of-mass advance x(t) at every record, its directional derivatives
  ``∂x(t)/∂θ · u_k``, and the norm of the state's tangent ``‖∂s(t)/∂θ · u_k‖``.  One
  simulation gives the derivative of the mean speed ``v(h) = (x(h) − x(0)) / h`` for every
  horizon h at once.
* :func:`gradient_norm_estimate` — ``‖∇v‖`` from K random unit directions
  (``E[(∇v·u)²] = ‖∇v‖² / P`` for u uniform on the unit sphere).
* :func:`lyapunov_fit` — the finite-time Lyapunov exponent: the least-squares slope of
  ``log ‖δs(t)‖`` against t (1/s).  e^(λT) is how much a parameter nudge is amplified over T.
* :func:`slice_points` — points ``θ + t·d`` along unit directions d, for 1-D slices of the
  objective at scales from 1e-9 to 1e-1 (float64 needed below ~1e-7).

The march uses :class:`snakejax.control.gait.MarchPause` with one long march (no pause) so a
horizon of a few periods is a few periods of the controller itself.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ..control.controller import ControllerLayout
from ..control.gait import GaitConfig, MarchPause
from ..model.state import broadcast_state
from ..model.system import System
from ..physics import algebra as al
from ..physics.kinematics import initial_state
from ..physics.quantities import center_of_mass
from ..physics.simulate import simulate


class TangentRecords(eqx.Module):
    """Output of :func:`tangent_records`.

    Attributes:
        time: (H,) record times (s).
        x: (H,) centre-of-mass advance along +x since t = 0 (length units).
        dx: (K, H) directional derivatives ``∂x(t)/∂θ · u_k`` (length per parameter unit).
        state_norm: (K, H) ``‖∂s(t)/∂θ · u_k‖`` over the generalized coordinates and
            velocities (base pose, base velocity, hinge angles and rates).
        blew_up: () bool, the simulation failed (then nothing here is meaningful).
    """

    time: Float[Array, " H"]
    x: Float[Array, " H"]
    dx: Float[Array, "K H"]
    state_norm: Float[Array, "K H"]
    blew_up: Array


def tangent_records(
    system: System,
    theta: Float[ArrayLike, " P"],
    directions: Float[ArrayLike, "K P"],
    dt: Float[ArrayLike, ""],
    n_steps: int,
    record_every: int,
    layout: ControllerLayout | None = None,
    gait: GaitConfig | None = None,
) -> TangentRecords:
    """March ``n_steps`` steps and record x(t) and K tangents every ``record_every`` steps.

    The K directions are pushed through the engine as one batch of K candidates (one
    ``jax.jvp``; the primal is the same in every lane).

    Args:
        system: the model (vmappable over its leaves, e.g. contact stiffness).
        theta: (P,) controller; directions: (K, P) parameter-space directions.
        dt: step (s), may be traced.
        n_steps: static; must be a multiple of ``record_every``.
        gait: default one march of ``n_steps·dt`` + 1 s with the smooth PD gait
            (``pause="pd", switching="smooth"``), i.e. no pause inside the window.
    """
    layout = ControllerLayout(n_muscles=system.spec.n_muscles) if layout is None else layout
    if gait is None:
        gait = GaitConfig(march_time=1e3, max_pause=1.0, pause="pd", switching="smooth")
    f = system.dtype
    theta = jnp.asarray(theta, f)
    directions = jnp.asarray(directions, f)
    if directions.ndim != 2 or directions.shape[1] != theta.shape[0]:
        raise ValueError(f"directions must have shape (K, {theta.shape[0]}), got {directions.shape}")
    K = directions.shape[0]
    state0 = broadcast_state(initial_state(system), (K,))
    x0 = center_of_mass(system, state0)[0]

    def run(th):  # th: (K, P), every row theta; the tangent differs per lane
        policy = MarchPause(controller=layout.unflatten(th), muscle_map=system.muscle_map, config=gait)
        traj = simulate(system, state0, policy, dt, n_steps, stride=record_every)
        frames = jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, -2), traj.states)  # (..., H, K)
        xs = center_of_mass(system, frames)[0] - x0[None]  # (H, K)
        sv = jnp.concatenate([frames.pos, frames.quat, frames.vel, frames.q, frames.qd], axis=0)  # (D, H, K)
        return (xs, sv), (traj.states.time[:, 0], traj.blew_up[0])

    prim, tan, (times, blew) = jax.jvp(run, (jnp.broadcast_to(theta, (K,) + theta.shape),), (directions,), has_aux=True)
    xs, dxs, dsv = prim[0][:, 0], tan[0].T, tan[1]
    return TangentRecords(time=times, x=xs, dx=dxs, state_norm=jnp.sqrt(jnp.sum(dsv * dsv, axis=0)).T, blew_up=blew)


def random_directions(key, k: int, dim: int, dtype=None) -> Float[Array, "K P"]:
    """k directions uniform on the unit sphere in R^dim."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    u = jax.random.normal(key, (k, dim), dtype)
    return u / jnp.linalg.norm(u, axis=-1, keepdims=True)


def gradient_norm_estimate(directional: Float[ArrayLike, "... K"], dim: int) -> np.ndarray:
    """‖∇f‖ from K directional derivatives along random unit directions: √(P·mean_k (∇f·u_k)²)."""
    d = np.asarray(directional, dtype=float)
    return np.sqrt(dim * np.mean(d**2, axis=-1))


def lyapunov_fit(time: ArrayLike, norms: ArrayLike, t_min: float = 0.0, t_max: float | None = None) -> float:
    """Least-squares slope (1/s) of ``log norms`` against ``time`` over [t_min, t_max].

    ``norms`` may be (..., H): the log is averaged over leading axes (directions) first.
    Returns NaN where fewer than 3 finite points remain.
    """
    t = np.asarray(time, dtype=float)
    n = np.asarray(norms, dtype=float)
    logn = np.log(np.where(n > 0, n, np.nan))
    if logn.ndim > 1:
        logn = np.nanmean(logn.reshape(-1, logn.shape[-1]), axis=0)
    m = (t >= t_min) & np.isfinite(logn)
    if t_max is not None:
        m &= t <= t_max
    if m.sum() < 3:
        return float("nan")
    return float(np.polyfit(t[m], logn[m], 1)[0])


def slice_points(theta: ArrayLike, directions: ArrayLike, offsets: ArrayLike) -> np.ndarray:
    """``θ + t·d`` for every direction d (D, P) and offset t (T,): shape (D, T, P), float64."""
    th = np.asarray(theta, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    t = np.asarray(offsets, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != th.shape[-1]:
        raise ValueError(f"directions must have shape (D, {th.shape[-1]}), got {d.shape}")
    return th[None, None, :] + t[None, :, None] * d[:, None, :]


# -- chaos of a gait on the objective itself ----------------------------------------------------

SHAPE_VELOCITY = ("attitude (roll, pitch)", "base angular velocity", "base velocity", "hinge angles", "hinge rates")
"""The coordinates whose perturbations :func:`gait_chaos` follows: everything but the base
position and heading, which the ground's symmetries make neutral."""


class GaitChaos(eqx.Module):
    """Output of :func:`gait_chaos` (numpy leaves).

    Attributes:
        time: (H,) record times (s).
        state_norm: (K, H) norm of each start-state tangent over the shape-and-velocity
            coordinates (:data:`SHAPE_VELOCITY`; rad, rad/s and length/s together).
        lyapunov: the largest finite-time Lyapunov exponent (1/s): the least-squares slope of
            the direction-averaged ``log state_norm`` over the horizon (:func:`lyapunov_fit`).
            Negative: perturbations of the body's shape and velocities die out.
        amplification: ``exp(lyapunov · horizon)``, how much such a perturbation grows.
        grad_norm: (H,) ``‖∇v(t)‖``, the gradient of the mean speed ``v(t) = (x(t) − x(0)) / t``
            with respect to the controller, estimated from its K random unit directions
            (:func:`gradient_norm_estimate`; per parameter unit).
        growth: ``‖∇v‖`` at the horizon over ``‖∇v‖`` after the first cycle (horizon / cycles).
        blew_up: the simulation failed (then nothing here is meaningful).
    """

    time: np.ndarray
    state_norm: np.ndarray
    lyapunov: float
    amplification: float
    grad_norm: np.ndarray
    growth: float
    blew_up: bool


def _shape_velocity(states) -> list:
    """The leaves of ``states`` whose tangents :func:`gait_chaos` measures: ``[quat, vel, q, qd]``.
    The attitude enters as its world-frame rotation's horizontal components
    (:func:`_attitude_tangent`; a heading change rotates them, keeping their norm)."""
    return [states.quat, states.vel, states.q, states.qd]


def _attitude_tangent(quat, dquat):
    """World-frame rotation vector of a quaternion tangent: the vector part of ``2 δq ⊗ q*``."""
    conj = [quat[0], -quat[1], -quat[2], -quat[3]]
    return [2.0 * c for c in al.quat_mul(list(dquat), conj)[1:]]


def gait_chaos(
    system: System,
    theta: Float[ArrayLike, " P"],
    dt: float,
    n_steps: int,
    layout: ControllerLayout | None = None,
    config=None,
    directions: int = 8,
    record_every: int = 100,
    seed: int = 0,
) -> GaitChaos:
    """How chaotic a gait is on the objective's own rollout (march/pause gait, ``config``).

    Pushes ``directions`` random start-state tangents (unit norm over
    :data:`SHAPE_VELOCITY`: attitude about horizontal world axes, base velocities, hinge angles
    and rates; position, heading and the friction anchors untouched) and ``directions`` random
    unit controller tangents through :func:`snakejax.task.objective.rollout` in one
    ``jax.jvp`` (2K lanes of the same primal), recording every ``record_every`` steps.

    Args:
        theta: (P,) controller; n_steps: a multiple of ``record_every`` (the horizon).
        config: :class:`snakejax.task.objective.ObjectiveConfig` (default: the original's).
        seed: of the random directions.
    """
    from .objective import ObjectiveConfig, rollout

    layout = ControllerLayout(n_muscles=system.spec.n_muscles) if layout is None else layout
    config = ObjectiveConfig() if config is None else config
    if directions < 1:
        raise ValueError(f"directions must be a positive integer, got {directions}")
    if record_every < 1 or n_steps % record_every:
        raise ValueError(f"record_every must be a positive integer dividing n_steps={n_steps}, got {record_every}")
    f = system.dtype
    K = int(directions)
    theta = jnp.asarray(theta, f)
    if theta.shape != (layout.n_params,):
        raise ValueError(f"theta must have shape ({layout.n_params},), got {theta.shape}")
    s0 = broadcast_state(initial_state(system), (2 * K,))
    k_att, k_vel, k_q, k_qd, k_th = jax.random.split(jax.random.PRNGKey(seed), 5)
    nj = system.spec.n_joints
    # Start-state tangents, lanes 0..K-1: a world-frame tilt (x, y) and the velocities.
    phi = jax.random.normal(k_att, (2, K), f)
    dvel = jax.random.normal(k_vel, (6, K), f)
    dq = jax.random.normal(k_q, (nj, K), f)
    dqd = jax.random.normal(k_qd, (nj, K), f)
    norm = jnp.sqrt(jnp.sum(phi**2, 0) + jnp.sum(dvel**2, 0) + jnp.sum(dq**2, 0) + jnp.sum(dqd**2, 0))
    phi, dvel, dq, dqd = phi / norm, dvel / norm, dq / norm, dqd / norm
    q0 = [s0.quat[i, :K] for i in range(4)]
    dquat = [0.5 * c for c in al.quat_mul([jnp.zeros_like(phi[0]), phi[0], phi[1], jnp.zeros_like(phi[0])], q0)]
    pad = lambda x: jnp.concatenate([x, jnp.zeros_like(x)], axis=-1)  # noqa: E731  # lanes K..2K-1: none
    ds = jax.tree_util.tree_map(jnp.zeros_like, s0)
    ds = eqx.tree_at(lambda s: (s.quat, s.vel, s.q, s.qd), ds, (pad(jnp.stack(dquat)), pad(dvel), pad(dq), pad(dqd)))
    # Controller tangents, lanes K..2K-1: random unit directions.
    dth = jnp.concatenate([jnp.zeros((K, theta.size), f), random_directions(k_th, K, theta.size, f)])
    thetas = jnp.broadcast_to(theta, (2 * K, theta.size))
    def run(state, th):
        out, states = rollout(system, th, dt, n_steps, layout, config, state=state, record_every=record_every)
        frames = jax.tree_util.tree_map(lambda v: jnp.moveaxis(v, 0, -2), states)  # batch (H, 2K)
        return (center_of_mass(system, frames)[0], _shape_velocity(frames)), (frames.time[:, 0], out.blew_up[0])

    (x, sv), (dx, dsv), (times, blew) = jax.jvp(run, (s0, thetas), (ds, dth), has_aux=True)
    # Start-state tangents (lanes 0..K-1): the attitude's horizontal world components, the rest as they are.
    quat, dquat_t = [sv[0][i, :, :K] for i in range(4)], [dsv[0][i, :, :K] for i in range(4)]
    att = _attitude_tangent(quat, dquat_t)[:2]
    sq = sum(a * a for a in att) + sum(jnp.sum(v[..., :K] ** 2, axis=0) for v in dsv[1:])  # (H, K)
    state_norm = np.sqrt(np.asarray(sq, float)).T
    t = np.asarray(times, float)
    horizon = n_steps * float(dt)
    lam = lyapunov_fit(t, state_norm)
    # Controller tangents (lanes K..2K-1): the mean speed's directional derivatives.
    elapsed = np.where(t > 0, t, np.nan)
    dv = np.asarray(dx, float)[:, K:] / elapsed[:, None]  # (H, K)
    grad_norm = gradient_norm_estimate(dv, theta.size)
    first = int(np.argmin(np.abs(t - horizon / config.n_cycles)))
    return GaitChaos(time=t, state_norm=state_norm, lyapunov=lam, amplification=float(np.exp(lam * horizon)),
                     grad_norm=grad_norm, growth=float(grad_norm[-1] / grad_norm[first]), blew_up=bool(blew))
