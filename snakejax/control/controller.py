"""The original's muscle controller: periodic tent-basis torque profiles.

Muscle k's torque at time t (torque units, mass·length²/s²) is

    τ_k(t) = A · Σ_j (w_kj − ½) · B_j((t mod T) / T),

with amplitude ``A = 80``, weights ``w_kj ∈ [0, 1]`` (j = 0..N−1) and period ``T``.  The
original quotes the weight range as [−0.5, 0.5] but publishes weights in [0, 1]; the −½
offset reconciles the two: the published numbers are stored as they are, the torque uses
``w − ½``, so each muscle's torque lies in [−A/2, A/2] = [−40, 40].  ``B_j`` is the tent
(hat) function of node j at phase j/N with half-width 1/N (T/N in time), periodic with
period 1, so the sum is the periodic piecewise-linear interpolation of the node values
``A·(w_kj − ½)``.  Muscle torques reach the joints through ``System.muscle_map`` (by default
every joint of a muscle receives its full torque).

Period units: the original states T ∈ [50, 250] without units and reports a learned period
of 0.736576 s.  Both hold if the range is counted in steps of 5 ms, so here T is in seconds
with bounds [0.25, 1.25] s (:data:`PERIOD_MIN`, :data:`PERIOD_MAX`); 0.736576 s is 147.3
such steps.

Flat parameter layout (``n_params = n_muscles·N + 1``, 28 for the default N = 9)::

    theta = [w_00 … w_0(N−1),  w_10 … w_1(N−1),  …,  w_(M−1)0 … w_(M−1)(N−1),  T]

i.e. muscle-major weights, then the period in seconds.

**Controller families** (``snakejax train --family``): the original's (3 muscles, each N tents, one
period: ``muscles``); one muscle per joint (``joints``: ``WormSpec(n_muscles=9)``, 9·N + 1
numbers); and a travelling wave (``wave``, :attr:`ControllerLayout.wave`): one shared profile of
N tent weights, every muscle k playing it with a phase lag of k·λ cycles,

    τ_k(t) = A · Σ_j (w_j − ½) · B_j(t/T − k·λ),   λ ∈ [0, 1],

N + 2 numbers ``[w_0 … w_(N−1), T, λ]`` — on one muscle per joint, a wave running down the body
at λ cycles per joint.  A wave may leave chosen muscles out (``silent_muscles``: no open-loop
torque, ``w ≡ ½``): on a pitch-yaw worm the ``pitch-wave`` family plays the wave on the pitch
muscles only, and its yaw muscles move by the steering feedback alone.

**Steering** (``ControllerLayout.steer_muscles``, a closed-loop family for worms with yaw
joints): one gain ``g_k`` per steering muscle is appended after the period, and during a
march those muscles add heading feedback to their tent torque,

    τ_k += A · clip(g_k · e, −1, 1),   e = heading − target ∈ (−π, π],

with ``e`` the body's heading error (:func:`snakejax.physics.quantities.body_direction`),
saturated at the amplitude A; gains lie in ``[−steer_gain_max, steer_gain_max]`` (per rad),
so the sign that steers back is learned.  Without steering muscles the layout is the
original's and a vector is exactly as before.  :class:`ControllerLayout` is the
static description of that layout (counts and bounds); :class:`TentController` is the
structured, traced form.  Optimizers should work on the unconstrained form
(:meth:`ControllerLayout.from_unconstrained`, a sigmoid onto the box) so every iterate is a
valid controller; user input goes through :meth:`ControllerLayout.validate`.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from ..physics.algebra import lead_reduce, mul, total
from ..physics.quantities import body_direction, heading_error

AMPLITUDE = 80.0
"""Torque amplitude A (torque units): a weight of 1 (0) gives +A/2 (−A/2) at its node."""

PERIOD_UNIT = 0.005
"""Seconds per unit of the original's period range [50, 250]."""

PERIOD_MIN = 50 * PERIOD_UNIT
"""Smallest period, 0.25 s."""

PERIOD_MAX = 250 * PERIOD_UNIT
"""Largest period, 1.25 s."""

DEFAULT_N_NODES = 9
"""Tent functions per muscle in the original."""

STEER_GAIN_MAX = 5.0
"""Bound of the steering gains (per rad of heading error): 5/rad saturates at 11.5°."""


def tent_basis(phase: Float[ArrayLike, "*s"], n_nodes: int) -> Float[Array, " N *s"]:
    """Periodic tent functions at ``phase`` (in cycles; any real, period 1), node axis first.

    Node j sits at phase j/N; ``B_j(s) = max(0, 1 − N·|d_j|)`` with ``d_j`` the signed
    periodic distance from s to j/N in [−½, ½).  At most two tents are non-zero and they
    sum to one (partition of unity), so ``Σ_j values_j B_j(s)`` interpolates ``values``
    linearly and periodically.  For N = 1 the single tent overlaps itself and the periodic
    sum is the constant 1.

    Returns:
        (N, *phase.shape) basis values in [0, 1].
    """
    if not isinstance(n_nodes, (int, np.integer)) or n_nodes < 1:
        raise ValueError(f"tent_basis: n_nodes must be a positive integer, got {n_nodes!r}")
    phase = jnp.asarray(phase)
    if not jnp.issubdtype(phase.dtype, jnp.floating):
        phase = phase.astype(jnp.result_type(float))
    if n_nodes == 1:
        return jnp.ones((1,) + phase.shape, phase.dtype)
    dt = np.dtype(phase.dtype)
    nodes = (np.arange(n_nodes, dtype=dt) / np.asarray(n_nodes, dt)).reshape((n_nodes,) + (1,) * phase.ndim)
    d = jnp.mod(phase[None] - nodes + 0.5, 1.0) - 0.5
    return jnp.maximum(0.0, 1.0 - n_nodes * jnp.abs(d))


class TentController(eqx.Module):
    """Structured controllers, batch last: weights (n_muscles, N, *batch) in [0, 1] and
    periods (*batch) in s.  A single controller is batch shape ``()``.

    Build from flat vectors with :meth:`ControllerLayout.unflatten`.
    """

    weights: Float[Array, " nm N *batch"]
    period: Float[Array, " *batch"]
    amplitude: float = eqx.field(static=True, default=AMPLITUDE)
    steer_gain: Float[Array, " ns *batch"] | None = None
    steer_muscles: tuple[int, ...] = eqx.field(static=True, default=())
    heading: float = eqx.field(static=True, default=0.0)
    lag: Float[Array, " *batch"] | None = None

    def muscle_torques(self, t: Float[ArrayLike, " *batch"], kin=None) -> Float[Array, " nm *batch"]:
        """τ_k(t) = A Σ_j (w_kj − ½) B_j(t/T − k·λ), shape (n_muscles, *batch), torque units
        (λ = ``lag``, cycles per muscle, 0 when None), plus the steering feedback on the
        steering muscles when ``kin`` (the kinematics) is given."""
        t = jnp.asarray(t, self.weights.dtype)
        nm, n = self.weights.shape[:2]
        if self.lag is None:
            basis = tent_basis(t / self.period, n)[None]  # (1, N, *batch)
        else:  # one phase per muscle: (nm, N, *batch)
            phase = [t / self.period - k * self.lag for k in range(nm)]
            basis = jnp.stack([tent_basis(ph, n) for ph in phase])
        tau = self.amplitude * lead_reduce(jnp.add, (self.weights - 0.5) * basis, (1,))
        if not self.steer_muscles or kin is None:
            return tau
        err = heading_error(body_direction(kin), self.heading)
        rows = [tau[k] for k in range(tau.shape[0])]
        for i, k in enumerate(self.steer_muscles):
            rows[k] = rows[k] + self.amplitude * jnp.clip(self.steer_gain[i] * err, -1.0, 1.0)
        return jnp.stack(rows)

    def joint_torques(self, muscle_map, t: Float[ArrayLike, " *batch"], kin=None) -> Float[Array, " nj *batch"]:
        """Joint torques ``muscle_map @ τ(t)``, shape (n_joints, *batch).  ``muscle_map``
        (nj, nm) is an array or nested floats (folded: zero gains cost nothing); ``kin``
        feeds the steering muscles (see :meth:`muscle_torques`)."""
        muscle = self.muscle_torques(t, kin)
        mm = muscle_map if isinstance(muscle_map, list) else _fold(muscle_map)
        rows = [total(mul(mm[j][k], muscle[k]) for k in range(muscle.shape[0])) for j in range(len(mm))]
        return jnp.stack([jnp.broadcast_to(jnp.asarray(r, muscle.dtype), muscle.shape[1:]) for r in rows])


def _fold(x):
    if isinstance(x, jax.core.Tracer):
        return x
    return np.asarray(x, dtype=float).tolist()


@dataclasses.dataclass(frozen=True)
class ControllerLayout:
    """Static layout of a flat controller vector (hashable; safe as a jit static argument).

    Attributes:
        n_muscles: muscles (must match ``WormSpec.n_muscles``); original 3.
        n_nodes: tent functions per muscle, N; original 9.
        period_min, period_max: period bounds (s); default [0.25, 1.25] (see module doc).
        amplitude: torque amplitude A (torque units); original 80.
        steer_muscles: muscles with heading feedback, one gain each after the period
            (default none: the original's open-loop layout); usually ``WormSpec.yaw_muscles``.
        steer_gain_max: gain bound (per rad), default :data:`STEER_GAIN_MAX`.
        wave: the travelling-wave family: one profile of ``n_nodes`` weights shared by all
            muscles, and a phase lag λ ∈ [0, 1] cycles per muscle after the period.
        silent_muscles: (wave only) muscles that do not play the wave: no open-loop torque,
            only their steering feedback if they steer (default none; file version 4).
    """

    n_muscles: int = 3
    n_nodes: int = DEFAULT_N_NODES
    period_min: float = PERIOD_MIN
    period_max: float = PERIOD_MAX
    amplitude: float = AMPLITUDE
    steer_muscles: tuple[int, ...] = ()
    steer_gain_max: float = STEER_GAIN_MAX
    wave: bool = False
    silent_muscles: tuple[int, ...] = ()

    def __post_init__(self):
        for name in ("n_muscles", "n_nodes"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"ControllerLayout.{name} must be a positive integer, got {v!r}")
        if not (
            math.isfinite(self.period_min) and math.isfinite(self.period_max) and 0 < self.period_min < self.period_max
        ):
            raise ValueError(
                f"ControllerLayout period bounds must satisfy 0 < period_min < period_max, "
                f"got [{self.period_min!r}, {self.period_max!r}]"
            )
        if not (math.isfinite(self.amplitude) and self.amplitude > 0):
            raise ValueError(f"ControllerLayout.amplitude must be positive, got {self.amplitude!r}")
        steer = tuple(int(k) for k in self.steer_muscles)
        if any(not 0 <= k < self.n_muscles for k in steer) or len(set(steer)) != len(steer):
            raise ValueError(
                f"ControllerLayout.steer_muscles must be distinct muscle indices in [0, {self.n_muscles}), "
                f"got {self.steer_muscles!r}"
            )
        object.__setattr__(self, "steer_muscles", steer)
        silent = tuple(int(k) for k in self.silent_muscles)
        if any(not 0 <= k < self.n_muscles for k in silent) or len(set(silent)) != len(silent):
            raise ValueError(
                f"ControllerLayout.silent_muscles must be distinct muscle indices in [0, {self.n_muscles}), "
                f"got {self.silent_muscles!r}"
            )
        if silent and not self.wave:
            raise ValueError("ControllerLayout.silent_muscles is for the wave family (a tent muscle has its own weights)")
        if silent and len(silent) == self.n_muscles:
            raise ValueError("ControllerLayout.silent_muscles leaves no muscle to play the wave")
        object.__setattr__(self, "silent_muscles", silent)
        if not (math.isfinite(self.steer_gain_max) and self.steer_gain_max > 0):
            raise ValueError(f"ControllerLayout.steer_gain_max must be positive, got {self.steer_gain_max!r}")

    @property
    def family(self) -> str:
        """``"wave"`` for the travelling-wave layout, else ``"tents"`` (one profile per muscle)."""
        return "wave" if self.wave else "tents"

    @property
    def n_weights(self) -> int:
        """Tent weights: one profile per muscle, or one shared (``wave``)."""
        return self.n_nodes if self.wave else self.n_muscles * self.n_nodes

    @property
    def n_steer(self) -> int:
        return len(self.steer_muscles)

    @property
    def period_index(self) -> int:
        """Index of the period in the flat vector (``n_weights``)."""
        return self.n_weights

    @property
    def n_params(self) -> int:
        """Length of the flat vector: ``n_weights + 1 (+ 1 lag for a wave) + n_steer``."""
        return self.n_weights + 1 + int(self.wave) + self.n_steer

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)``, each (n_params,): weights in [0, 1], period in [period_min,
        period_max], a wave's lag in [0, 1] cycles, steering gains in ``[−steer_gain_max,
        steer_gain_max]``."""
        g = np.full(self.n_steer, self.steer_gain_max)
        lag = ([0.0], [1.0]) if self.wave else ([], [])
        lo = np.concatenate([np.zeros(self.n_weights), [self.period_min], lag[0], -g])
        hi = np.concatenate([np.ones(self.n_weights), [self.period_max], lag[1], g])
        return lo, hi

    def names(self) -> list[str]:
        """Human-readable name of each flat entry (``w[k,j]`` or a wave's ``w[j]``, ``period``,
        ``lag``, ``gain[k]``)."""
        w = ([f"w[{j}]" for j in range(self.n_nodes)] if self.wave
             else [f"w[{k},{j}]" for k in range(self.n_muscles) for j in range(self.n_nodes)])
        return w + ["period"] + (["lag"] if self.wave else []) + [f"gain[{k}]" for k in self.steer_muscles]

    # -- boundary checks (concrete values only) ------------------------------------------
    def validate(self, theta: ArrayLike) -> np.ndarray:
        """Check a concrete vector (n_params,) or batch (B, n_params); return it as float64 numpy.

        Raises:
            ValueError: wrong shape, non-finite entries or entries outside :meth:`bounds`,
                naming the first offending entry.
        """
        arr = np.asarray(theta, dtype=float)
        if arr.ndim not in (1, 2) or arr.shape[-1] != self.n_params:
            raise ValueError(
                f"controller parameters must have shape ({self.n_params},) or (B, {self.n_params}) "
                + (f"for a wave of {self.n_nodes} nodes + period + lag" if self.wave
                   else f"for {self.n_muscles} muscles x {self.n_nodes} nodes + period")
                + (f" + {self.n_steer} steering gains" if self.n_steer else "") + f", got {arr.shape}"
            )
        flat = arr.reshape(-1, self.n_params)
        names = self.names()
        bad = ~np.isfinite(flat)
        if bad.any():
            b, i = np.argwhere(bad)[0]
            raise ValueError(f"controller parameter {names[i]} (candidate {b}) is not finite: {flat[b, i]!r}")
        lo, hi = self.bounds()
        out = (flat < lo) | (flat > hi)
        if out.any():
            b, i = np.argwhere(out)[0]
            raise ValueError(
                f"controller parameter {names[i]} (candidate {b}) = {flat[b, i]!r} is outside its bounds "
                f"[{lo[i]:g}, {hi[i]:g}]" + (" (period in seconds)" if i == self.n_weights else "")
            )
        return arr

    # -- structured <-> flat (traceable) ---------------------------------------------------
    def unflatten(self, theta: Float[ArrayLike, " *batch P"], heading: float = 0.0) -> TentController:
        """Flat vectors (*batch, n_params) → a batch-last :class:`TentController` (no checks;
        traceable): weights (nm, N, *batch), period (*batch), steering gains (ns, *batch)
        steering towards ``heading`` (rad)."""
        theta = jnp.asarray(theta)
        if theta.ndim < 1 or theta.shape[-1] != self.n_params:
            raise ValueError(f"unflatten expects shape (*batch, {self.n_params}), got {theta.shape}")
        batch = theta.shape[:-1]
        if self.wave:  # the shared profile, every muscle but the silent ones (w = ½: no torque)
            w = jnp.moveaxis(theta[..., : self.n_nodes], -1, 0)
            w = jnp.broadcast_to(w[None], (self.n_muscles,) + w.shape)
            if self.silent_muscles:
                plays = np.ones((self.n_muscles,) + (1,) * (w.ndim - 1), bool)
                plays[list(self.silent_muscles)] = False
                w = jnp.where(plays, w, jnp.asarray(0.5, w.dtype))
        else:
            w = theta[..., : self.n_weights].reshape(batch + (self.n_muscles, self.n_nodes))
            w = jnp.moveaxis(w, (-2, -1), (0, 1))
        first_gain = self.n_weights + 1 + int(self.wave)
        gains = jnp.moveaxis(theta[..., first_gain:], -1, 0) if self.n_steer else None
        lag = theta[..., self.n_weights + 1] if self.wave else None
        return TentController(weights=w, period=theta[..., self.n_weights], amplitude=self.amplitude,
                              steer_gain=gains, steer_muscles=self.steer_muscles, heading=float(heading), lag=lag)

    def flatten(self, controller: TentController) -> Float[Array, " *batch P"]:
        """:class:`TentController` → flat (*batch, n_params)."""
        w = controller.weights
        if w.shape[:2] != (self.n_muscles, self.n_nodes):
            raise ValueError(
                f"controller weights must have shape ({self.n_muscles}, {self.n_nodes}, *batch), got {w.shape}"
            )
        batch = w.shape[2:]
        if self.wave:
            if controller.lag is None:
                raise ValueError("a wave layout needs the controller's phase lag")
            parts = [jnp.moveaxis(w[0], 0, -1), jnp.asarray(controller.period)[..., None],
                     jnp.asarray(controller.lag)[..., None]]
        else:
            flat = jnp.moveaxis(w, (0, 1), (-2, -1)).reshape(batch + (self.n_weights,))
            parts = [flat, jnp.asarray(controller.period)[..., None]]
        if self.n_steer:
            if controller.steer_gain is None or controller.steer_gain.shape[0] != self.n_steer:
                raise ValueError(f"controller needs {self.n_steer} steering gains (ns, *batch)")
            parts.append(jnp.moveaxis(controller.steer_gain, 0, -1))
        return jnp.concatenate(parts, axis=-1)

    # -- unconstrained reparametrisation (traceable) ----------------------------------------
    def from_unconstrained(self, z: Float[ArrayLike, "... P"]) -> Float[Array, "... P"]:
        """Map any real vector(s) into the box: ``lo + (hi − lo)·sigmoid(z)``.

        Every output is a valid controller (strictly inside the bounds, up to rounding),
        so optimizers can search over ``z`` freely.  Smooth, batched over leading axes.
        """
        z = jnp.asarray(z)
        lo, hi = (jnp.asarray(b, z.dtype) for b in self.bounds())
        return lo + (hi - lo) * jax.nn.sigmoid(z)

    def to_unconstrained(self, theta: Float[ArrayLike, "... P"], eps: float = 1e-6) -> Float[Array, "... P"]:
        """Inverse of :meth:`from_unconstrained` (logit), clipping to ``[eps, 1 − eps]`` of the box
        so that boundary values (a weight of exactly 0 or 1) map to finite numbers."""
        theta = jnp.asarray(theta)
        lo, hi = (jnp.asarray(b, theta.dtype) for b in self.bounds())
        u = jnp.clip((theta - lo) / (hi - lo), eps, 1.0 - eps)
        return jnp.log(u) - jnp.log1p(-u)

    def project(self, theta: Float[ArrayLike, "... P"]) -> Float[Array, "... P"]:
        """Clip vector(s) onto the box (for projected-gradient or mutation schemes); NaN stays NaN."""
        theta = jnp.asarray(theta)
        lo, hi = (jnp.asarray(b, theta.dtype) for b in self.bounds())
        return jnp.clip(theta, lo, hi)

    def sample(self, key: PRNGKeyArray, shape: tuple[int, ...] = (), dtype=None) -> Float[Array, "... P"]:
        """Uniform random controllers in the box, shape ``shape + (n_params,)``."""
        lo, hi = self.bounds()
        dtype = jnp.result_type(float) if dtype is None else dtype
        return jax.random.uniform(
            key,
            tuple(shape) + (self.n_params,),
            dtype=dtype,
            minval=jnp.asarray(lo, dtype),
            maxval=jnp.asarray(hi, dtype),
        )


# -- the original's learned controller -------------------------------------------------------

LEE2009_PERIOD = 0.736576
"""Learned period (s) of the original's published controller."""

LEE2009_WEIGHTS = (
    (0.419852, 0.449261, 0.107661, 0.939927, 0.678625, 0.021192, 0.0284052, 0.507091, 0.554658),
    (0.924705, 0.886051, 0.0, 0.158451, 0.293836, 0.969938, 0.233705, 0.349936, 0.127819),
    (0.966276, 0.828953, 0.674043, 0.638104, 0.502207, 0.878337, 0.832906, 0.95565, 0.672078),
)
"""Published weights of muscles 1–3 (rows), nine nodes each, in [0, 1]."""


def lee2009() -> np.ndarray:
    """The original's published controller as a flat vector (28,), for :class:`ControllerLayout` ()."""
    return np.concatenate([np.asarray(LEE2009_WEIGHTS, dtype=float).reshape(-1), [LEE2009_PERIOD]])


PRESETS = {"lee2009": lee2009}
"""Named controllers: name → function returning the flat vector for the default layout."""
