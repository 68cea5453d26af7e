"""Time stepping: the pure :func:`step` and the scanned :func:`simulate`.

The integrator is semi-implicit (symplectic) Euler on the generalized coordinates:
velocities are updated with the accelerations at the current state, then positions with the
new velocities; the base orientation is advanced by the exact exponential of the new body
angular velocity and re-normalised.
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ..model.state import State, check_state
from ..model.system import System
from . import spatial
from .contact import contact_forces
from .dynamics import forward_dynamics, gravity_wrenches, passive_torques
from .kinematics import forward_kinematics

METHODS = ("semi_implicit", "rk4")

#: Default time step (s), chosen by ``experiments/contact_study.py`` with the default contact
#: constants: stable with a 2× margin, < 1% rest penetration, and a gait's 1-s path within 5%
#: of dt = 0.25 ms.  Longer horizons are chaotic at any dt (README, "Chaos").
DEFAULT_DT = 2e-3


class Derivative(eqx.Module):
    """Time derivatives of a state's continuous part (and the contact memory update)."""

    pos: Float[Array, "3"]
    quat: Float[Array, "4"]
    vel: Float[Array, "6"]
    q: Float[Array, " nj"]
    qd: Float[Array, " nj"]
    anchor: Float[Array, "nb P 3"]
    depth: Float[Array, ""]


def derivative(system: System, state: State, tau: Float[Array, " nj"]) -> Derivative:
    """Equations of motion: kinematics → contact and gravity → articulated-body dynamics."""
    kin = forward_kinematics(system, state)
    wrench, anchor, depth = contact_forces(system, kin, state.anchor)
    f_ext = wrench + gravity_wrenches(system, kin)
    tau_total = tau + passive_torques(system, state.q, state.qd)
    a0, qdd = forward_dynamics(system, kin, state.qd, tau_total, f_ext)
    w = state.vel[:3]
    quat_dot = 0.5 * spatial.quat_mul(state.quat, jnp.concatenate([jnp.zeros_like(w[:1]), w]))
    return Derivative(
        pos=kin.R[0] @ state.vel[3:], quat=quat_dot, vel=a0, q=state.qd, qd=qdd, anchor=anchor, depth=jnp.max(depth)
    )


def step(system: System, state: State, tau: Float[Array, " nj"], dt, method: str = "semi_implicit") -> State:
    """Advance one step of length ``dt`` (s) under applied hinge torques ``tau`` (nj,).

    ``method="semi_implicit"`` (default) is symplectic Euler; ``"rk4"`` is the classical
    fourth-order Runge-Kutta on (pos, quat, vel, q, qd), with the quaternion re-normalised
    and the friction anchors updated from the first stage — a high-order reference for
    smooth (contact-free) motion.
    """
    return step_with_depth(system, state, tau, dt, method)[0]


def step_with_depth(system: System, state: State, tau, dt, method: str = "semi_implicit"):
    """:func:`step`, also returning the deepest contact penetration at the start state."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    k1 = derivative(system, state, tau)
    if method == "semi_implicit":
        # Update the base velocity in world-aligned axes, where a free body's velocity is
        # constant: the body-frame update would integrate the frame's rotation (-ω × v)
        # explicitly and spiral energy outwards.
        R0 = spatial.quat_to_matrix(state.quat)
        w, v = state.vel[:3], state.vel[3:]
        w_world = R0 @ (w + dt * k1.vel[:3])
        v_world = R0 @ (v + dt * (k1.vel[3:] + jnp.cross(w, v)))
        qd = state.qd + dt * k1.qd
        pos = state.pos + dt * v_world
        quat = spatial.quat_normalize(spatial.quat_mul(state.quat, spatial.quat_exp(dt * (R0.T @ w_world))))
        R1 = spatial.quat_to_matrix(quat)
        vel = jnp.concatenate([R1.T @ w_world, R1.T @ v_world])
        new = State(pos=pos, quat=quat, vel=vel, q=state.q + dt * qd, qd=qd, anchor=k1.anchor, time=state.time + dt)
        return new, k1.depth

    def shifted(k, h):
        return State(
            pos=state.pos + h * k.pos,
            quat=state.quat + h * k.quat,
            vel=state.vel + h * k.vel,
            q=state.q + h * k.q,
            qd=state.qd + h * k.qd,
            anchor=state.anchor,
            time=state.time + h,
        )

    k2 = derivative(system, shifted(k1, dt / 2), tau)
    k3 = derivative(system, shifted(k2, dt / 2), tau)
    k4 = derivative(system, shifted(k3, dt), tau)
    comb = lambda a, b, c, d: (a + 2 * b + 2 * c + d) * (dt / 6)  # noqa: E731
    new = State(
        pos=state.pos + comb(k1.pos, k2.pos, k3.pos, k4.pos),
        quat=spatial.quat_normalize(state.quat + comb(k1.quat, k2.quat, k3.quat, k4.quat)),
        vel=state.vel + comb(k1.vel, k2.vel, k3.vel, k4.vel),
        q=state.q + comb(k1.q, k2.q, k3.q, k4.q),
        qd=state.qd + comb(k1.qd, k2.qd, k3.qd, k4.qd),
        anchor=k1.anchor,
        time=state.time + dt,
    )
    return new, k1.depth


class Policy(eqx.Module):
    """Torque program interface: ``tau, carry = policy(t, state, carry)``.

    ``init(state)`` gives the initial carry (any pytree; the march/pause controller keeps its
    phase clock there).  Open-loop programs ignore ``state`` and ``carry``.
    """

    def init(self, state: State):
        return jnp.zeros((), state.time.dtype)

    def __call__(self, t, state: State, carry):
        raise NotImplementedError


class TimeFunction(Policy):
    """Open-loop torque program given as a function ``t ↦ tau`` (nj,)."""

    fn: Callable = eqx.field(static=True)

    def __call__(self, t, state, carry):
        return self.fn(t), carry


class TorqueArray(Policy):
    """Open-loop torque program given as an array of per-step torques (n_steps, nj)."""

    torques: Float[Array, "n nj"]

    def init(self, state):
        return jnp.zeros((), jnp.int32)

    def __call__(self, t, state, carry):
        return self.torques[carry], carry + 1


class Trajectory(eqx.Module):
    """Result of :func:`simulate`.

    Attributes:
        states: the state every ``stride`` steps, stacked on a leading axis of length
            ``n_steps // stride`` (the first entry is after ``stride`` steps).
        final: the last state (frozen at the last good state if the run blew up).
        blew_up: () bool, True if the state became non-finite or a generalized velocity
            exceeded ``system.blowup_speed``.  Such a run must not be scored.
        blowup_time: () time of the first bad step (inf if none).
        max_depth: () deepest contact penetration seen (length units).
        carry: the torque program's final carry (see :class:`Policy`), e.g. the march/pause
            clock and whatever a monitoring policy accumulated.
    """

    states: State
    final: State
    blew_up: Bool[Array, ""]
    blowup_time: Float[Array, ""]
    max_depth: Float[Array, ""]
    carry: object

    def raise_if_blew_up(self):
        """Raise ``FloatingPointError`` if (any member of a batch of) this run blew up."""
        if np.any(np.asarray(self.blew_up)):
            t = np.asarray(self.blowup_time)
            raise FloatingPointError(f"simulation blew up at t = {np.min(t):.4g} s (non-finite or runaway velocity)")
        return self


def _as_policy(program, n_steps: int, nj: int) -> Policy:
    if isinstance(program, Policy):
        return program
    if callable(program):
        return TimeFunction(program)
    arr = jnp.asarray(program)
    if arr.ndim != 2 or arr.shape != (n_steps, nj):
        raise ValueError(f"torque program array must have shape (n_steps, n_joints) = ({n_steps}, {nj}), got {arr.shape}")
    if not isinstance(arr, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(arr))):
        raise ValueError("torque program contains NaN or inf")
    return TorqueArray(arr)


def _is_ok(system: System, s: State) -> Bool[Array, ""]:
    finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(s)]))
    speed = jnp.max(jnp.abs(jnp.concatenate([s.vel, s.qd])))
    return finite & (speed < system.blowup_speed)


def simulate(
    system: System,
    state: State,
    program,
    dt,
    n_steps: int,
    stride: int = 1,
    method: str = "semi_implicit",
    remat: bool = False,
) -> Trajectory:
    """Integrate ``n_steps`` steps of ``dt`` under a torque program, recording every ``stride``.

    Args:
        system: the model.
        state: initial state.
        program: hinge torques, one of: an array (n_steps, nj); a function ``t ↦ (nj,)``; a
            :class:`Policy` (closed-loop, with carry).
        dt: step (s), > 0.  May be traced (vmap over dt with a fixed ``n_steps``).
        n_steps: number of steps (static); must be a multiple of ``stride``.
        stride: record every ``stride`` steps (static).
        method: ``"semi_implicit"`` (default) or ``"rk4"``; see :func:`step`.
        remat: checkpoint each block of ``stride`` steps for reverse mode: the backward pass
            stores only the ``n_steps / stride`` block-boundary states and recomputes the
            steps inside a block, so memory is O(n_steps/stride + stride) instead of
            O(n_steps) (choose ``stride ≈ sqrt(n_steps)``) for about one extra forward pass.

    A step that produces a non-finite state or a runaway velocity is rejected: the state
    freezes at the last good one and ``blew_up`` is set, so nothing downstream scores it.
    A *bounded* instability (e.g. contact "buzz" with a too-stiff spring at a large dt) is
    not caught by this test; ``experiments/contact_study.py`` maps where it happens.
    """
    if not isinstance(n_steps, (int, np.integer)) or n_steps <= 0:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    if not isinstance(stride, (int, np.integer)) or stride <= 0 or n_steps % stride:
        raise ValueError(f"stride must be a positive integer dividing n_steps={n_steps}, got {stride!r}")
    if not isinstance(dt, jax.core.Tracer):
        dts = np.asarray(dt)
        if not np.all(np.isfinite(dts)) or np.any(dts <= 0):
            raise ValueError(f"dt must be positive and finite, got {dt!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    check_state(system, state)
    nj = system.spec.n_joints
    policy = _as_policy(program, n_steps, nj)
    dt = jnp.asarray(dt, system.dtype)

    t0 = jnp.asarray(state.time, system.dtype)

    def one(carry, _):
        s, pc, bad, t_bad, depth, k = carry
        tau, pc_new = policy(s.time, s, pc)
        new, d = step_with_depth(system, s, jnp.asarray(tau, system.dtype), dt, method)
        # The clock is t0 + k·dt from an integer step count, not a running sum: summing dt in
        # float32 drifts by ~n·ulp(t) (a few steps over 15 s at dt = 0.5 ms), which would
        # shift every phase switch of the gait.
        k = k + 1
        new = eqx.tree_at(lambda x: x.time, new, t0 + k.astype(system.dtype) * dt)
        ok = _is_ok(system, new) & ~bad
        s = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, s)
        t_bad = jnp.where(bad | ok, t_bad, new.time)
        depth = jnp.where(bad, depth, jnp.maximum(depth, d))
        return (s, pc_new, bad | ~ok, t_bad, depth, k), None

    def block(carry, _):
        carry, _ = jax.lax.scan(one, carry, None, length=stride)
        return carry, carry[0]

    if remat:
        block = jax.checkpoint(block)

    f = system.dtype
    init = (state, policy.init(state), jnp.array(False), jnp.array(jnp.inf, f), jnp.zeros((), f), jnp.zeros((), jnp.int32))
    (final, carry, bad, t_bad, depth, _), states = jax.lax.scan(block, init, None, length=n_steps // stride)
    return Trajectory(states=states, final=final, blew_up=bad, blowup_time=t_bad, max_depth=depth, carry=carry)

