"""The original's objective: forward speed over three march/pause cycles, zero if the worm fell.

For one controller, :func:`rollout` runs the march/pause gait (:mod:`snakejax.control.gait`) from the
straight worm resting on the terrain until ``n_cycles`` cycles are complete and measures:

* **distance** — advance of the body's centre of mass (all segments, mass-weighted) along
  the target heading in the terrain's base plane at the start point
  (``Terrain.forward``; heading 0, the original's objective, is ``Terrain.uphill``: +x on flat
  ground, up the slope on a plane), from t = 0 to the end of the last cycle (length units).
* **lateral_drift** — the same displacement across the target heading (base plane, positive
  to the left), and **heading_error** — the body's heading when the last cycle ended
  (:func:`snakejax.physics.quantities.body_direction`) minus the target, wrapped to (−π, π] (rad).
* **pause_bend** — the largest joint angle at the end of any pause of the window (rad): how
  straight the pause controller left the body before the next march (the original's
  worry once joints turn).
* **time** — the duration of those cycles on the simulation clock ``State.time`` (s); it
  varies with the pauses under hard switching.
* **speed** = distance / time (length/s), and **body_lengths_per_s** = speed / body length.
* **fell** — some segment rolled past ``roll_threshold`` (default 60°) at some step of the
  measured window.  A segment's roll is the tilt of its hinge axis (local +y) out of the
  ground plane, ``asin(|y_b · n|)`` with n the terrain normal under it: pitching (the
  worm's own bending) leaves it at 0, lying on its side gives 90°.
* **score** — the original's objective: ``speed`` if the run is valid and did not fall, else 0.
* **surrogate** — :func:`smooth_score`, a smooth stand-in for gradient-based optimizers:
  ``gate·speed − (1 − gate)·fall_penalty`` where ``gate`` is a sigmoid of the worst roll
  (in angle, width ``roll_width``) instead of the hard threshold.  With ``fall_penalty = 0``
  and ``roll_width → 0`` it tends to ``score``.  Use it with
  ``GaitConfig(pause="pd", switching="smooth")`` for a rollout that is smooth in the
  parameters.

A rollout that blew up (non-finite state or runaway velocity, see
:func:`snakejax.physics.integrator.simulate`) during the measured window is **never scored as a
number**: ``blew_up`` is True, ``score`` and ``surrogate`` are 0 (NaN-free, so population
statistics stay finite) and ``speed``, ``distance``, ``body_lengths_per_s`` are NaN.  A run
whose horizon ended before ``n_cycles`` cycles has ``completed = False`` and score 0.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from ..control.controller import ControllerLayout
from ..control.gait import GaitCarry, GaitConfig, MarchPause, pause_torque
from ..model.state import State, broadcast_state, check_state
from ..model.system import System
from ..physics import algebra as al
from ..physics.kinematics import Kinematics, initial_state
from ..physics.params import Params
from ..physics.quantities import body_direction, com_of, heading_error
from ..physics.simulate import Policy, as_dt, check_steps, run


@dataclasses.dataclass(frozen=True)
class ObjectiveConfig:
    """Static objective settings (hashable; a jit static argument).

    Attributes:
        gait: the march/pause settings.
        n_cycles: march/pause cycles averaged over (original: 3).
        roll_threshold: a segment rolled past this (rad) means the worm fell (default 60°).
        roll_width: sigmoid width of the surrogate's fall gate, in roll angle (rad).
        fall_penalty: surrogate value of a fallen worm (length/s, >= 0); 0 matches ``score``.
        heading: target direction of travel (rad from +x, counter-clockwise seen from
            above); 0 is the original's objective.
        heading_penalty: subtracted from ``score`` and ``surrogate`` per rad of final
            ``|heading_error|`` (length/s per rad, >= 0); 0, the default, is the original's
            objective.  For training gaits that must keep their heading.
    """

    gait: GaitConfig = GaitConfig()
    n_cycles: int = 3
    roll_threshold: float = math.radians(60.0)
    roll_width: float = math.radians(5.0)
    fall_penalty: float = 0.0
    heading: float = 0.0
    heading_penalty: float = 0.0

    def __post_init__(self):
        if not isinstance(self.gait, GaitConfig):
            raise ValueError(f"ObjectiveConfig.gait must be a GaitConfig, got {type(self.gait).__name__}")
        if not isinstance(self.n_cycles, int) or self.n_cycles < 1:
            raise ValueError(f"ObjectiveConfig.n_cycles must be a positive integer, got {self.n_cycles!r}")
        if not 0 < self.roll_threshold < math.pi / 2:
            raise ValueError(f"ObjectiveConfig.roll_threshold must be in (0, pi/2) rad, got {self.roll_threshold!r}")
        if not (math.isfinite(self.roll_width) and self.roll_width > 0):
            raise ValueError(f"ObjectiveConfig.roll_width must be positive, got {self.roll_width!r}")
        if not (math.isfinite(self.fall_penalty) and self.fall_penalty >= 0):
            raise ValueError(f"ObjectiveConfig.fall_penalty must be finite and >= 0, got {self.fall_penalty!r}")
        if not (isinstance(self.heading, (int, float)) and math.isfinite(self.heading)):
            raise ValueError(f"ObjectiveConfig.heading must be a finite angle in rad, got {self.heading!r}")
        if not (math.isfinite(self.heading_penalty) and self.heading_penalty >= 0):
            raise ValueError(f"ObjectiveConfig.heading_penalty must be finite and >= 0, got {self.heading_penalty!r}")

    @property
    def max_time(self) -> float:
        """Longest possible measured window, ``n_cycles·(march_time + max_pause)`` (s)."""
        return self.n_cycles * self.gait.cycle_max


def horizon_steps(config: ObjectiveConfig, dt: float) -> int:
    """Steps that always cover ``n_cycles`` cycles at step ``dt`` (s): the longest window plus
    one step of slack per phase switch (each switch happens on a step boundary)."""
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be positive and finite, got {dt!r}")
    return int(math.ceil(config.max_time / dt - 1e-9)) + 2 * config.n_cycles + 2


def segment_roll_sin(prm: Params, kin: Kinematics) -> Float[Array, " nb *batch"]:
    """``sin(roll)`` of every segment: ``|y_b · n|``, the component of its hinge axis (local +y)
    along the terrain normal below it.  0 upright or pitched, 1 lying on its side."""
    _, n = prm.ground(kin.pst[0], kin.pst[1])
    y = [kin.Rst[a][1] for a in range(3)]
    return jnp.abs(al.dot(y, n))


class MonitorCarry(eqx.Module):
    """What :class:`ObjectiveMonitor` tracks along a rollout, per candidate.

    Attributes:
        gait: the gait's phase clock.
        max_roll_sin: (*batch) worst ``sin(roll)`` so far in the measured window.
        end_com: (3, *batch) centre of mass when the last cycle ended (valid once ``done``).
        end_time: (*batch) time when the last cycle ended (s).
        end_direction: (2, *batch) :func:`~snakejax.physics.quantities.body_direction` when the last cycle ended.
        pause_bend: (*batch) largest ``|q_j|`` at the end of a pause so far (rad).
        done: (*batch) bool, the ``n_cycles``-th cycle has ended.
    """

    gait: GaitCarry
    max_roll_sin: Float[Array, " *batch"]
    end_com: Float[Array, " 3 *batch"]
    end_time: Float[Array, " *batch"]
    end_direction: Float[Array, " 2 *batch"]
    pause_bend: Float[Array, " *batch"]
    done: Bool[Array, " *batch"]


class ObjectiveMonitor(Policy):
    """Wraps the gait: same torques, plus roll tracking and the end-of-window snapshot.

    After the last cycle the worm holds the pause controller (the rest of the fixed-length
    horizon is not measured).
    """

    gait: MarchPause
    system: System
    n_cycles: int = eqx.field(static=True)

    def init(self, state: State) -> MonitorCarry:
        f, b = state.time.dtype, state.batch_shape
        return MonitorCarry(
            gait=self.gait.init(state),
            max_roll_sin=jnp.zeros(b, f),
            end_com=jnp.zeros((3,) + b, f),
            end_time=jnp.zeros(b, f),
            end_direction=jnp.zeros((2,) + b, f),
            pause_bend=jnp.zeros(b, f),
            done=jnp.zeros(b, bool),
        )

    def __call__(self, t, state: State, kin: Kinematics, carry: MonitorCarry):
        prm = Params(self.system, len(state.batch_shape))
        tau, g = self.gait(t, state, kin, carry.gait)
        finishing = (g.cycles >= self.n_cycles) & ~carry.done
        done = carry.done | finishing
        tau = jnp.where(done, pause_torque(self.gait.config, state.q, state.qd), tau)
        roll = al.lead_reduce(jnp.maximum, segment_roll_sin(prm, kin), (0,))
        new = MonitorCarry(
            gait=g,
            max_roll_sin=jnp.where(carry.done, carry.max_roll_sin, jnp.maximum(carry.max_roll_sin, roll)),
            end_com=jnp.where(finishing, jnp.stack(com_of(prm, kin)), carry.end_com),
            end_time=jnp.where(finishing, t, carry.end_time),
            end_direction=jnp.where(finishing, jnp.stack(body_direction(kin)), carry.end_direction),
            pause_bend=jnp.where((g.cycles > carry.gait.cycles) & ~carry.done,
                                 jnp.maximum(carry.pause_bend, al.lead_reduce(jnp.maximum, jnp.abs(state.q), (0,))),
                                 carry.pause_bend),
            done=done,
        )
        return tau, new


class Outcome(eqx.Module):
    """Score and diagnostics of rollouts, every field of the candidates' batch shape (*batch).

    Attributes:
        score: the original's objective (length/s): ``speed``, or 0 if fell or invalid.
        surrogate: smooth stand-in for gradients (length/s), 0 if invalid; see module doc.
        speed: forward COM speed along the uphill direction (length/s); NaN if blew up.
        body_lengths_per_s: ``speed / spec.length``; NaN if blew up.
        distance: forward COM advance (length units); NaN if blew up.
        time: measured duration (s); the blow-up time if the run blew up.
        max_roll: worst segment roll in the window (rad).
        lateral_drift: COM displacement across the target heading, positive to the left
            (length units); NaN if blew up.
        heading_error: body heading at the end of the window minus the target, in
            (−π, π] (rad); NaN if blew up.
        pause_bend: largest joint angle at the end of a pause in the window (rad).
        fell: bool, ``max_roll > roll_threshold``.
        blew_up: bool, the simulation failed inside the measured window.
        completed: bool, all ``n_cycles`` cycles ended within the horizon.
    """

    score: Float[Array, " *batch"]
    surrogate: Float[Array, " *batch"]
    speed: Float[Array, " *batch"]
    body_lengths_per_s: Float[Array, " *batch"]
    distance: Float[Array, " *batch"]
    time: Float[Array, " *batch"]
    max_roll: Float[Array, " *batch"]
    lateral_drift: Float[Array, " *batch"]
    heading_error: Float[Array, " *batch"]
    pause_bend: Float[Array, " *batch"]
    fell: Bool[Array, " *batch"]
    blew_up: Bool[Array, " *batch"]
    completed: Bool[Array, " *batch"]

    @property
    def valid(self) -> Bool[Array, ""]:
        """Completed without blowing up: the speed is a real measurement."""
        return self.completed & ~self.blew_up


def roll_angle(roll_sin: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """``asin`` of a roll sine, clipped just below 1 so its gradient stays finite (rad)."""
    return jnp.arcsin(jnp.clip(roll_sin, 0.0, 1.0 - 1e-6))


def smooth_score(speed, max_roll_sin, config: ObjectiveConfig) -> Float[Array, ""]:
    """The surrogate ``gate·speed − (1 − gate)·fall_penalty``.

    ``gate = sigmoid((θ_thr − θ_max) / roll_width)``, a sigmoid in the worst roll angle
    instead of the hard threshold.  The worst roll is a hard max over segments and time,
    differentiable almost everywhere.
    """
    gate = jax.nn.sigmoid((config.roll_threshold - roll_angle(max_roll_sin)) / config.roll_width)
    return gate * speed - (1.0 - gate) * config.fall_penalty


def rollout(
    system: System,
    theta: Float[ArrayLike, " *batch P"],
    dt,
    n_steps: int,
    layout: ControllerLayout | None = None,
    config: ObjectiveConfig | None = None,
    state: State | None = None,
    checkpoint_every: int | None = None,
    unroll: int = 1,
    record_every: int | None = None,
    remat_steps: bool = False,
) -> Outcome:
    """Score flat controller vectors ``theta`` (*batch, n_params) on ``system``.

    One controller (P,) is batch shape ``()``; a population (B, P) is scored in one
    elementwise program with (B,) outcomes.  Pure and traceable in ``system``'s leaves,
    ``theta`` and ``dt`` (differentiate it, or ``vmap`` it over slopes, frictions or step sizes
    with one static ``n_steps``, e.g. :func:`horizon_steps` of the smallest dt).  ``theta`` is
    not range-checked here (it may be traced); use :meth:`ControllerLayout.validate` or
    ``from_unconstrained`` upstream.

    Args:
        system: the model (terrain, friction, spec).
        theta: flat controller parameters, see :mod:`snakejax.control.controller`.
        dt: step (s), a scalar or one per candidate.
        n_steps: simulated steps (static); at least ``horizon_steps(config, dt)``.
        layout: the parameter layout (default: N = 9 for the spec's muscles);
            ``layout.n_muscles`` must equal the spec's.
        config: objective settings (default :class:`ObjectiveConfig`()).
        state: start state, batch ``()`` (shared) or the candidates' batch (default
            :func:`snakejax.initial_state`).
        checkpoint_every: for reverse-mode gradients with bounded memory: checkpoint blocks
            of this many steps; ``n_steps`` is rounded up to a multiple of it (steps after the
            measured window do not change the result).
        remat_steps: also rematerialise every step, so the backward pass stores no
            per-step residuals (it re-linearises each step just before transposing it); with
            ``checkpoint_every`` inside each block (one more forward pass), without it over
            the whole rollout (every step's start state is kept: O(n) memory, no block
            recomputed).  See :func:`snakejax.physics.simulate.run`.  Values are unchanged.
        unroll: ``jax.lax.scan`` unroll factor of the step loop.
        record_every: also return the states every k steps (``n_steps`` a multiple of k),
            recorded by the very step loop that is scored: ``(outcome, states)`` with leaves
            ``(n_steps // k, ..., *batch)``.
    """
    layout = ControllerLayout(n_muscles=system.spec.n_muscles) if layout is None else layout
    config = ObjectiveConfig() if config is None else config
    if layout.n_muscles != system.spec.n_muscles:
        raise ValueError(
            f"controller layout has {layout.n_muscles} muscles but the worm spec has {system.spec.n_muscles}"
        )
    f = system.dtype
    theta = jnp.asarray(theta, f)
    if theta.ndim < 1 or theta.shape[-1] != layout.n_params:
        raise ValueError(
            f"theta must have shape (*batch, {layout.n_params}) (candidates × parameters), got {theta.shape}"
        )
    batch = theta.shape[:-1]
    state = initial_state(system) if state is None else state
    if state.batch_shape == () and batch != ():
        state = broadcast_state(state, batch)
    if check_state(system, state) != batch:
        raise ValueError(f"state batch {state.batch_shape} does not match the controllers' batch {batch}")
    if record_every is not None:
        if checkpoint_every is not None or remat_steps:
            raise ValueError("record_every cannot be combined with checkpoint_every or remat_steps")
        stride, remat, total = int(record_every), False, n_steps
        if stride < 1 or n_steps % stride:
            raise ValueError(f"record_every must be a positive integer dividing n_steps={n_steps}, got {record_every!r}")
    elif checkpoint_every is None:
        stride, remat, total = n_steps, ("steps" if remat_steps else False), n_steps
    else:
        k = int(checkpoint_every)
        if k < 1:
            raise ValueError(f"checkpoint_every must be a positive integer, got {checkpoint_every!r}")
        stride, remat, total = k, ("blocks+steps" if remat_steps else True), -(-n_steps // k) * k
    check_steps(total, stride)
    prm = Params(system, len(batch))
    dt = as_dt(dt, f, batch)
    monitor = objective_monitor(system, theta, layout, config)
    # Everything measured is in the monitor's carry; records are only for pictures.
    (final, carry, blew, t_bad, _), records = run(prm, state, monitor, monitor.init(state), dt, total, stride,
                                                  remat, unroll)
    outcome = measure(system, config, state, final, carry, blew, t_bad)
    return outcome if record_every is None else (outcome, records)


def objective_monitor(system: System, theta: Float[ArrayLike, " *batch P"], layout: ControllerLayout,
                      config: ObjectiveConfig) -> ObjectiveMonitor:
    """The policy the objective runs: the march/pause gait of controllers ``theta`` wrapped in
    the :class:`ObjectiveMonitor` (torques plus what :func:`measure` needs)."""
    gait = MarchPause(controller=layout.unflatten(theta, heading=config.heading), muscle_map=system.muscle_map,
                      config=config.gait)
    return ObjectiveMonitor(gait=gait, system=system, n_cycles=config.n_cycles)


def measure(system: System, config: ObjectiveConfig, start: State, final: State, carry: MonitorCarry, blew, t_bad
            ) -> Outcome:
    """The :class:`Outcome` of a rollout from ``start`` that ended in ``final`` with the
    :class:`ObjectiveMonitor`'s ``carry`` and the simulator's blow-up flag and time (batch of
    ``start``).  Any engine that steps the worm under the monitor's torques is scored by it
    (:mod:`snakejax.task.witness` does so in MuJoCo)."""
    batch = start.batch_shape
    prm = Params(system, len(batch))
    start_com = jnp.stack(com_of(prm, Kinematics(prm, start)))
    terrain = system.terrain
    if config.heading == 0.0:
        ahead = terrain.uphill(start_com[0], start_com[1])
    else:
        ahead = terrain.forward(start_com[0], start_com[1], config.heading)
    ahead = jnp.stack([jnp.broadcast_to(c, batch) for c in ahead])
    # Across: base normal × ahead (in the base plane, to the left of the heading).
    n = [jnp.broadcast_to(c, batch) for c in terrain.base_normal(start_com[0], start_com[1])]
    left = jnp.stack(al.cross(n, list(ahead)))
    completed = carry.done
    final_kin = Kinematics(prm, final)
    end_com = jnp.where(completed, carry.end_com, jnp.stack(com_of(prm, final_kin)))
    end_time = jnp.where(completed, carry.end_time, final.time)
    end_dir = jnp.where(completed, carry.end_direction, jnp.stack(body_direction(final_kin)))
    move = end_com - start_com
    distance = al.lead_reduce(jnp.add, move * ahead, (0,))
    drift = al.lead_reduce(jnp.add, move * left, (0,))
    return score_outcome(system, config, distance, end_time - start.time, carry.max_roll_sin, completed,
                         blew, t_bad, carry.end_time, start.time,
                         lateral_drift=drift, heading_err=heading_error(end_dir, config.heading),
                         pause_bend=carry.pause_bend)


def score_outcome(system: System, config: ObjectiveConfig, distance, elapsed, max_sin, completed, blew, t_bad,
                  window_end, t0, lateral_drift=None, heading_err=None, pause_bend=None) -> Outcome:
    """The scoring rule (elementwise over the batch).

    ``distance`` along the uphill direction over the ``elapsed`` measured time, the worst
    ``sin(roll)`` of the window, whether all cycles ``completed``, and the simulator's blow-up
    flag and time; ``window_end`` is when the last cycle ended and ``t0`` the start time;
    ``lateral_drift`` and ``heading_err`` (default 0; NaN if blew up) and ``pause_bend``
    (default 0) are passed through.
    """
    f = system.dtype
    # A blow-up after the window closed does not spoil the measurement.
    blew_up = blew & ~(completed & (t_bad > window_end))
    speed = distance / jnp.where(elapsed > 0, elapsed, 1.0)
    fell = max_sin > math.sin(config.roll_threshold)
    valid = completed & ~blew_up
    nan = jnp.asarray(jnp.nan, f)
    zero = jnp.zeros((), f)
    penalty = 0.0
    if config.heading_penalty and heading_err is not None:
        penalty = config.heading_penalty * jnp.abs(jnp.where(blew_up, 0.0, heading_err))
    return Outcome(
        score=jnp.where(valid & ~fell, speed - penalty, zero),
        surrogate=jnp.where(valid, smooth_score(speed, max_sin, config) - penalty, zero),
        speed=jnp.where(blew_up, nan, speed),
        body_lengths_per_s=jnp.where(blew_up, nan, speed / system.spec.length),
        distance=jnp.where(blew_up, nan, distance),
        time=jnp.where(blew_up, t_bad - t0, elapsed),
        max_roll=roll_angle(max_sin),
        lateral_drift=jnp.where(blew_up, nan, zero if lateral_drift is None else lateral_drift),
        heading_error=jnp.where(blew_up, nan, zero if heading_err is None else heading_err),
        pause_bend=jnp.broadcast_to(zero if pause_bend is None else pause_bend, jnp.shape(speed)),
        fell=fell,
        blew_up=blew_up,
        completed=completed,
    )
