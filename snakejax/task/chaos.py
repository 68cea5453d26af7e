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
