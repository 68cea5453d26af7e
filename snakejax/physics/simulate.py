"""The one step loop: torque programs, the clock, blow-up freezing, recording and checkpointing.

:func:`simulate` integrates a batch of worms (any batch shape, candidates last) under a
torque program; :func:`run` is the loop itself, shared with the objective's rollout
(:func:`snakejax.task.objective.rollout`), which is a :class:`Policy` like any other.

* **Clock**: ``t = t0 + k·dt`` from an integer step counter, not a running sum (summing dt in
  float32 drifts by ~n·ulp(t), which would shift every phase switch of the gait).
* **Blow-up**: a step that produces a non-finite state or a generalized velocity at or above
  ``system.blowup_speed`` is rejected per candidate: that candidate freezes at its last good
  state, ``blew_up`` is set and ``blowup_time`` records the first bad step, so nothing
  downstream scores it.  A *bounded* instability (contact buzz with a too-stiff spring at a
  large dt) is not caught by this test.
* **Recording**: every ``stride`` steps (default: only the final state).
* **Checkpointing** (``remat=True``): each block of ``stride`` steps is a ``jax.checkpoint``,
  so reverse mode stores only the block-boundary states and recomputes inside a block:
  memory O(n/stride + stride) instead of O(n) (choose stride ≈ √n) for about one extra
  forward pass.  ``remat="steps"`` checkpoints each step instead: the forward pass keeps
  every step's start state (O(n) memory, ~280 values a step) and the backward pass
  re-linearises each step just before transposing it, so no per-step residual tape exists
  and nothing is recomputed twice (the fused gradient kernel's choice: its tape streams
  through memory instead of overflowing the caches).  ``remat="blocks+steps"`` does both:
  O(n/stride + stride) memory for one more forward pass.
"""

from __future__ import annotations

import abc
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ..model.state import State, check_state
from ..model.system import System
from . import algebra as al
from .integrator import METHODS
from .integrator import step_with_depth as _step
from .kinematics import Kinematics
from .params import Params

DEFAULT_DT = 5e-4
"""Default time step (s), the one default of dt that evaluation, training and the CLI use.

Chosen by ``experiments/dt_study.py``: at 0.5 ms the 1-s centre-of-mass path of every gait
studied (``lee2009``, a travelling wave, trained muscle and wave gaits) lies within 5 % of the
dt = 0.25 ms path; at 2 ms (the earlier default, stable by
``experiments/contact_study.py``) only one of four did, at 1 ms three.  Runs and controller
scores measured at 2 ms say so where they are quoted."""


class Policy(eqx.Module):
    """Torque program interface: ``tau, carry = policy(t, state, kin, carry)``.

    ``t`` is the clock ``(*batch)`` (s), ``state`` the current :class:`State`, ``kin`` its
    :class:`~snakejax.physics.kinematics.Kinematics` (computed once per step and shared with
    the physics), ``carry`` any pytree from :meth:`init`.  Returns hinge torques
    ``(nj, *batch)`` (torque units) and the next carry.
    """

    def init(self, state: State):
        return jnp.zeros((), jnp.int32)

    @abc.abstractmethod
    def __call__(self, t, state: State, kin: Kinematics, carry):
        """Torques (nj, *batch) and the next carry."""


class TimeFunction(Policy):
    """Open-loop torques ``fn(t)``: ``t (*batch) ↦ (nj, *batch)`` (or (nj,), shared)."""

    fn: Callable = eqx.field(static=True)

    def __call__(self, t, state, kin, carry):
        tau = jnp.asarray(self.fn(t), state.q.dtype)
        nj = state.q.shape[0]
        if tau.shape == (nj,):
            tau = jnp.reshape(tau, tau.shape + (1,) * t.ndim)
        elif tau.shape != state.q.shape:
            raise ValueError(
                f"torque function must return shape (n_joints,) or (n_joints, *batch) = {state.q.shape}, got {tau.shape}"
            )
        return jnp.broadcast_to(tau, state.q.shape), carry


class TorqueArray(Policy):
    """Open-loop torques given per step, ``(n_steps, nj, *batch)``."""

    torques: Float[Array, " n nj *batch"]

    def __call__(self, t, state, kin, carry):
        return self.torques[carry], carry + 1


class Trajectory(eqx.Module):
    """Result of :func:`simulate`.

    Attributes:
        states: the state every ``stride`` steps, leaves ``(n_steps // stride, ..., *batch)``
            (the first entry is after ``stride`` steps).
        final: the last state (frozen at the last good state for a candidate that blew up).
        blew_up: (*batch) bool: the state became non-finite or a generalized velocity
            reached ``system.blowup_speed``.  Such a run must not be scored.
        blowup_time: (*batch) time of the first bad step (inf if none).
        max_depth: (*batch) deepest contact penetration seen (length units).
        carry: the torque program's final carry.
    """

    states: State
    final: State
    blew_up: Bool[Array, " *batch"]
    blowup_time: Float[Array, " *batch"]
    max_depth: Float[Array, " *batch"]
    carry: object

    def raise_if_blew_up(self):
        """Raise ``FloatingPointError`` if any candidate of this run blew up."""
        if np.any(np.asarray(self.blew_up)):
            t = np.asarray(self.blowup_time)
            raise FloatingPointError(f"simulation blew up at t = {np.min(t):.4g} s (non-finite or runaway velocity)")
        return self


def is_ok(prm: Params, s: State) -> Bool[Array, " *batch"]:
    """Finite generalized state and speeds below ``blowup_speed``, per candidate.

    The friction anchors are not scanned: a new anchor is the contact point (finite when the
    previous state was) plus the tangential force over ``kt``, and that force enters the body
    wrenches, so a non-finite anchor makes the velocities of the same step non-finite.
    """
    finite = None
    for x in (s.pos, s.quat, s.vel, s.q, s.qd):
        fx = jnp.isfinite(al.tree_reduce(jnp.add, [r * 0 for r in al.rows(x)]))  # x·0 = 0 iff x finite
        finite = fx if finite is None else finite & fx
    speed = al.tree_reduce(jnp.maximum, [jnp.abs(r) for r in al.rows(s.vel) + al.rows(s.qd)])
    return finite & jnp.isfinite(s.time) & (speed < prm.blowup_speed)


REMAT = (False, True, "steps", "blocks+steps")
"""What :func:`run` rematerialises in reverse mode: nothing, blocks of ``stride`` steps,
each step, or both (module doc)."""


def run(prm: Params, state: State, policy_fn, carry0, dt, n_steps: int, stride: int, remat: bool | str = False,
        unroll: int = 1, method: str = "semi_implicit"):
    """The step loop.  ``policy_fn(t, state, kin, carry) -> (tau, carry)``.

    ``remat``: ``False``, ``True`` (checkpoint each block of ``stride`` steps), ``"steps"``
    (each step) or ``"blocks+steps"`` (both; module doc).

    Returns ``((final, carry, blew_up, blowup_time, max_depth), records)`` with the states
    every ``stride`` steps stacked on a leading axis of ``records``.
    """
    f = prm.dtype
    batch = state.batch_shape
    t0 = state.time

    def one(c, _):
        s, pc, bad, t_bad, depth, k = c
        kin = Kinematics(prm, s)
        tau, pc_new = policy_fn(s.time, s, kin, pc)
        new, d = _step(prm, s, kin, jnp.asarray(tau, f), dt, method)
        k = k + 1
        new = eqx.tree_at(lambda x: x.time, new, t0 + k.astype(f) * dt)
        # Materialised once: XLA would otherwise fuse the whole check into every select below.
        ok = al.barrier((is_ok(prm, new) & ~bad).astype(f)) > 0.5
        s = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, s)
        t_bad = jnp.where(bad | ok, t_bad, new.time)
        depth = jnp.where(bad, depth, jnp.maximum(depth, d))
        return (s, pc_new, bad | ~ok, t_bad, depth, k), None

    if remat not in REMAT:
        raise ValueError(f"remat must be one of {REMAT}, got {remat!r}")
    step_fn = jax.checkpoint(one) if remat in ("steps", "blocks+steps") else one

    def block(c, _):
        c, _ = jax.lax.scan(step_fn, c, None, length=stride, unroll=unroll)
        return c, c[0]

    if remat in (True, "blocks+steps"):
        block = jax.checkpoint(block)
    init = (state, carry0, jnp.zeros(batch, bool), jnp.full(batch, jnp.inf, f), jnp.zeros(batch, f),
            jnp.zeros((), jnp.int32))
    if n_steps == stride:  # one block: no outer loop of length 1 (its body would hold the whole tape)
        (s, pc, bad, t_bad, depth, _), last = block(init, None)
        states = jax.tree_util.tree_map(lambda x: x[None], last)
    else:
        (s, pc, bad, t_bad, depth, _), states = jax.lax.scan(block, init, None, length=n_steps // stride)
    return (s, pc, bad, t_bad, depth), states


def check_steps(n_steps, stride) -> None:
    if not isinstance(n_steps, (int, np.integer)) or n_steps <= 0:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    if not isinstance(stride, (int, np.integer)) or stride <= 0 or n_steps % stride:
        raise ValueError(f"stride must be a positive integer dividing n_steps={n_steps}, got {stride!r}")


def check_method(method) -> None:
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def as_dt(dt, dtype, batch: tuple[int, ...]):
    """``dt`` (s) as an array of ``dtype``: a scalar or one per candidate ``(*batch)``, > 0."""
    if not isinstance(dt, jax.core.Tracer):
        d = np.asarray(dt)
        if d.shape not in ((), batch):
            raise ValueError(f"dt must be a scalar or have the batch shape {batch}, got {d.shape}")
        if not np.all(np.isfinite(d)) or np.any(d <= 0):
            raise ValueError(f"dt must be positive and finite, got {dt!r}")
    elif jnp.shape(dt) not in ((), batch):
        raise ValueError(f"dt must be a scalar or have the batch shape {batch}, got {jnp.shape(dt)}")
    return jnp.asarray(dt, dtype)


def as_policy(program, n_steps: int, nj: int, batch: tuple[int, ...], dtype) -> Policy:
    """A :class:`Policy` from a torque program: a policy, a function of time, or an array."""
    if isinstance(program, Policy):
        return program
    if callable(program):
        return TimeFunction(program)
    arr = jnp.asarray(program, dtype)
    if arr.shape != (n_steps, nj) + batch:
        raise ValueError(
            f"torque array must have shape (n_steps, n_joints, *batch) = {(n_steps, nj) + batch} (batch last), "
            f"got {arr.shape}"
        )
    if not isinstance(arr, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(arr))):
        raise ValueError("torque array contains NaN or inf")
    return TorqueArray(arr)


def simulate(
    system: System,
    state: State,
    program,
    dt,
    n_steps: int,
    stride: int | None = None,
    method: str = "semi_implicit",
    remat: bool = False,
    unroll: int = 1,
) -> Trajectory:
    """Integrate ``n_steps`` steps of ``dt`` under a torque program.

    Args:
        system: the model (shared by the batch; vmap over it for a batch of models).
        state: initial state, any batch shape (:func:`snakejax.initial_state`).
        program: hinge torques: an array ``(n_steps, nj, *batch)``; a function
            ``t (*batch) ↦ (nj, *batch)``; or a :class:`Policy` (closed loop, with carry).
        dt: step (s), > 0: a scalar or ``(*batch)``; may be traced.
        n_steps: number of steps (static).
        stride: record every ``stride`` steps (static; must divide ``n_steps``; default
            ``n_steps``: only the final state).
        method: ``"semi_implicit"`` (default) or ``"rk4"`` (:mod:`snakejax.physics.integrator`).
        remat: checkpoint each block of ``stride`` steps for reverse mode (module doc).
        unroll: ``jax.lax.scan`` unroll factor of the inner step loop.
    """
    check_method(method)
    stride = n_steps if stride is None else stride
    check_steps(n_steps, stride)
    batch = check_state(system, state)
    nj = system.spec.n_joints
    policy = as_policy(program, n_steps, nj, batch, system.dtype)
    prm = Params(system, len(batch))
    dt = as_dt(dt, system.dtype, batch)

    def policy_fn(t, s, kin, pc):
        tau, pc = policy(t, s, kin, pc)
        if jnp.shape(tau) != (nj,) + batch:
            raise ValueError(f"torque program must return shape (n_joints, *batch) = {(nj,) + batch}, got {jnp.shape(tau)}")
        return tau, pc

    (final, carry, bad, t_bad, depth), states = run(
        prm, state, policy_fn, policy.init(state), dt, n_steps, stride, remat, unroll, method
    )
    return Trajectory(states=states, final=final, blew_up=bad, blowup_time=t_bad, max_depth=depth, carry=carry)


def step_with_depth(system: System, state: State, tau, dt, method: str = "semi_implicit"):
    """:func:`step`, also returning each candidate's deepest penetration at the start state."""
    check_method(method)
    batch = check_state(system, state)
    nj = system.spec.n_joints
    if jnp.shape(tau) != (nj,) + batch:
        raise ValueError(f"tau must have shape (n_joints, *batch) = {(nj,) + batch} (batch last), got {jnp.shape(tau)}")
    prm = Params(system, len(batch))
    dt = as_dt(dt, system.dtype, batch)
    return _step(prm, state, Kinematics(prm, state), jnp.asarray(tau, system.dtype), dt, method)


def step(system: System, state: State, tau, dt, method: str = "semi_implicit") -> State:
    """Advance every candidate one step of ``dt`` (s) under hinge torques ``tau`` (nj, *batch)."""
    return step_with_depth(system, state, tau, dt, method)[0]
