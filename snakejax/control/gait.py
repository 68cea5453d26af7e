"""The march / pause gait: a closed-loop :class:`~snakejax.physics.integrator.Policy`.

The worm alternates a **march** (the tent-basis controller, restarted at phase 0, for
``march_time`` seconds) and a **pause** that returns it to the straight pose.  A march plus
the following pause is one *cycle*.

Pause controllers (``GaitConfig.pause``), both bounded by ``pause_torque`` per joint:

* ``"constant"`` — the original's hand-tuned controller: a constant torque toward zero,
  ``τ_j = −pause_torque·sign(q_j)``, while joint j is bent by more than ``straight_tol``,
  zero otherwise.
* ``"pd"`` — a smooth PD law saturated by a tanh within the same limit,
  ``τ_j = −pause_torque·tanh((kp·q_j + kd·q̇_j) / pause_torque)`` (|τ_j| ≤ pause_torque).

Switching (``GaitConfig.switching``):

* ``"hard"`` — the original's: the march ends after ``march_time``; the pause ends at the
  first step where the body is straight and still (``max|q| < straight_tol`` and
  ``max|q̇| < still_tol``) or after ``max_pause`` seconds, whichever comes first.  Torques
  jump at the switches and the pause length depends on the state through a discrete test,
  so the end time of a cycle has no gradient.
* ``"smooth"`` — for gradient-based optimizers: the schedule is fixed in time (every pause
  lasts exactly ``max_pause``: an early exit is a discrete, state-dependent event), and the
  torque blends between march and pause with a C¹ smoothstep over ``blend_time`` at each
  switch; the constant-torque pause uses ``tanh(q/straight_tol)`` instead of the sign.
  The whole rollout is then as smooth in the controller parameters as the contact model.

Default: ``pause="constant"``, ``switching="hard"`` — the original's gait, so the default
objective is the original's and the ``lee2009`` preset is scored under the kind of pause it
was learned with.  The PD pause settles more reliably (docs/results.md gives the measured
fractions); the constant law keeps the joints chattering around its dead band.  Use ``pause="pd"`` for
reliable straightening, and together with ``switching="smooth"`` for gradients (the
smooth constant law ``tanh(q/straight_tol)`` is a stiff, undamped high-gain law).  With
either, a march often leaves joints folded at the ±90° limits with part of the body
resting on the ground, which 40 torque units cannot always undo within ``max_pause``:
such a pause ends on the timer.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ..model.state import State
from ..physics.algebra import lead_reduce
from ..physics.simulate import Policy
from .controller import TentController

PAUSE_MODES = ("constant", "pd")
SWITCHING_MODES = ("hard", "smooth")


@dataclasses.dataclass(frozen=True)
class GaitConfig:
    """Static march/pause settings (hashable; a jit static argument).

    Attributes:
        march_time: duration of each march (s).
        max_pause: longest pause (s); with ``switching="smooth"`` every pause lasts this long.
        pause: ``"constant"`` (the original's, default) or ``"pd"``; see module doc.
        pause_torque: torque limit of the pause controllers, per joint (torque units); the
            default 40 = A/2 is the largest torque a muscle can produce while marching.
        kp: PD stiffness (torque/rad).
        kd: PD damping (torque·s/rad).
        straight_tol: a joint counts as straight when ``|q| < straight_tol`` (rad).
        still_tol: a joint counts as still when ``|q̇| < still_tol`` (rad/s).
        switching: ``"hard"`` (default) or ``"smooth"``; see module doc.
        blend_time: march↔pause torque blend duration with ``switching="smooth"`` (s).
    """

    march_time: float = 3.0
    max_pause: float = 2.0
    pause: str = "constant"
    pause_torque: float = 40.0
    kp: float = 100.0
    kd: float = 20.0
    straight_tol: float = 0.05
    still_tol: float = 0.2
    switching: str = "hard"
    blend_time: float = 0.1

    def __post_init__(self):
        if self.pause not in PAUSE_MODES:
            raise ValueError(f"GaitConfig.pause must be one of {PAUSE_MODES}, got {self.pause!r}")
        if self.switching not in SWITCHING_MODES:
            raise ValueError(f"GaitConfig.switching must be one of {SWITCHING_MODES}, got {self.switching!r}")
        for name in ("march_time", "max_pause", "pause_torque", "straight_tol", "still_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"GaitConfig.{name} must be a positive finite number, got {v!r}")
        for name in ("kp", "kd", "blend_time"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"GaitConfig.{name} must be finite and >= 0, got {v!r}")
        if self.switching == "smooth" and 2 * self.blend_time > min(self.march_time, self.max_pause):
            raise ValueError(
                f"GaitConfig.blend_time={self.blend_time!r} is too long for march_time={self.march_time!r} "
                f"and max_pause={self.max_pause!r} (need 2·blend_time <= both)"
            )

    @property
    def cycle_max(self) -> float:
        """Longest cycle, march plus the longest pause (s)."""
        return self.march_time + self.max_pause


def settled(q: Float[Array, " nj *batch"], qd: Float[Array, " nj *batch"], straight_tol, still_tol) -> Bool[Array, " *batch"]:
    """True where every joint is straight (``|q| < straight_tol``) and still (``|q̇| < still_tol``)."""
    return (lead_reduce(jnp.maximum, jnp.abs(q), (0,)) < straight_tol) & (
        lead_reduce(jnp.maximum, jnp.abs(qd), (0,)) < still_tol
    )


def constant_pause_torque(q: Float[Array, " nj *batch"], torque, tol, smooth: bool = False) -> Float[Array, " nj *batch"]:
    """The original's pause: ``−torque·sign(q)`` where ``|q| > tol`` (else 0), per joint.

    With ``smooth=True``: ``−torque·tanh(q/tol)``, the same limit without the jumps.
    """
    if smooth:
        return -torque * jnp.tanh(q / tol)
    return jnp.where(jnp.abs(q) > tol, -torque * jnp.sign(q), 0.0)


def pd_pause_torque(q: Float[Array, " nj *batch"], qd: Float[Array, " nj *batch"], torque, kp, kd) -> Float[Array, " nj *batch"]:
    """Saturated PD toward q = 0: ``−torque·tanh((kp·q + kd·q̇)/torque)``, |τ| ≤ torque."""
    return -torque * jnp.tanh((kp * q + kd * qd) / torque)


def pause_torque(config: GaitConfig, q: Float[Array, " nj *batch"], qd: Float[Array, " nj *batch"]) -> Float[Array, " nj *batch"]:
    """The configured pause controller's joint torques (nj, *batch)."""
    if config.pause == "pd":
        return pd_pause_torque(q, qd, config.pause_torque, config.kp, config.kd)
    return constant_pause_torque(q, config.pause_torque, config.straight_tol, smooth=config.switching == "smooth")


def _smoothstep(x):
    """C¹ ramp: 0 for x ≤ 0, 1 for x ≥ 1, ``3x² − 2x³`` between."""
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class GaitCarry(eqx.Module):
    """Phase clock of the march/pause gait, per candidate.

    Attributes:
        marching: (*batch) bool, True during a march.
        phase_start: (*batch) time (s) at which the current march or pause began.
        cycles: (*batch) int32, completed cycles (march + pause).
    """

    marching: Bool[Array, " *batch"]
    phase_start: Float[Array, " *batch"]
    cycles: Int[Array, " *batch"]


class MarchPause(Policy):
    """March with ``controller`` for ``march_time``, pause to straighten, repeat.

    The march torque is ``muscle_map @ τ(t − t_march_start)`` (the controller restarts at
    phase 0 each march, from the straight pose).  See the module doc for pause and switching.

    Attributes:
        controller: the tent-basis controllers (batch last, matching the state's batch).
        muscle_map: (nj, nm) muscle → joint map (``System.muscle_map``).
        config: static :class:`GaitConfig`.
    """

    controller: TentController
    muscle_map: Float[Array, "nj nm"]
    config: GaitConfig = eqx.field(static=True)

    def init(self, state: State) -> GaitCarry:
        b = state.batch_shape
        return GaitCarry(marching=jnp.ones(b, bool), phase_start=jnp.asarray(state.time), cycles=jnp.zeros(b, jnp.int32))

    def __call__(self, t, state: State, kin, carry: GaitCarry):
        cfg = self.config
        if cfg.switching == "smooth":
            cycle = cfg.march_time + cfg.max_pause
            rel = t - carry.phase_start  # the clock started at the first march
            cyc = jnp.floor(rel / cycle)
            local = rel - cyc * cycle
            if cfg.blend_time > 0:
                gate = _smoothstep(local / cfg.blend_time) - _smoothstep((local - cfg.march_time) / cfg.blend_time)
            else:
                gate = (local < cfg.march_time).astype(local.dtype)
            march_tau = self.controller.joint_torques(self.muscle_map, local, kin)
            tau = gate * march_tau + (1.0 - gate) * pause_torque(cfg, state.q, state.qd)
            new = GaitCarry(marching=local < cfg.march_time, phase_start=carry.phase_start, cycles=cyc.astype(jnp.int32))
            return tau, new
        elapsed = t - carry.phase_start
        march_over = carry.marching & (elapsed >= cfg.march_time)
        pause_over = ~carry.marching & ((elapsed >= cfg.max_pause) | settled(state.q, state.qd, cfg.straight_tol, cfg.still_tol))
        switch = march_over | pause_over
        marching = carry.marching ^ switch
        start = jnp.where(switch, t, carry.phase_start)
        march_tau = self.controller.joint_torques(self.muscle_map, t - start, kin)
        tau = jnp.where(marching, march_tau, pause_torque(cfg, state.q, state.qd))
        new = GaitCarry(marching=marching, phase_start=start, cycles=carry.cycles + pause_over.astype(jnp.int32))
        return tau, new
