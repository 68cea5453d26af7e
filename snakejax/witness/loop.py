"""The witness step loop: any outside engine, stepped under snakejax's own gait code, scored by
snakejax's own objective.

An engine (:class:`Engine`) holds B copies of the worm.  Every step the loop reads their state
back as a snakejax :class:`~snakejax.model.state.State` (base position and body→world quaternion;
base velocity ``[ω; v]`` in the base frame; hinge angles and rates), hands it to the very policy
:func:`snakejax.task.objective.rollout` runs (:func:`~snakejax.task.objective.objective_monitor`:
the march/pause gait of any controller family, steering included, plus the objective's
bookkeeping), and applies its joint torques for one step (zero-order hold).  The run is scored by
:func:`~snakejax.task.objective.measure`: the same distance, fall and heading rules as snakejax.

A copy whose state goes bad (non-finite, or a speed past ``System.blowup_speed``, or a failure
the engine itself reports) is frozen at its last good state and reported as blown up, never
scored — as snakejax's own loop does.
"""

from __future__ import annotations

import abc

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from ..control.controller import ControllerLayout
from ..model.spec import WormSpec
from ..model.state import State, broadcast_state
from ..model.system import ContactParams
from ..model.terrain import Plane, Terrain
from ..physics.kinematics import Kinematics, initial_state
from ..physics.params import Params
from ..physics.simulate import is_ok
from ..task.objective import ObjectiveConfig, Outcome, horizon_steps, measure, objective_monitor


class Engine(abc.ABC):
    """B copies of one worm in an outside engine, stepped in lockstep."""

    dt: float

    @abc.abstractmethod
    def reset(self, start: State) -> None:
        """Put copy i in ``start``'s lane i (batch (B,), numpy-convertible leaves)."""

    @abc.abstractmethod
    def read(self) -> dict[str, np.ndarray]:
        """The copies' ``pos`` (3, B), ``quat`` (4, B), ``vel`` (6, B), ``q`` (nj, B), ``qd`` (nj, B)."""

    @abc.abstractmethod
    def step(self, tau: np.ndarray, alive: np.ndarray) -> np.ndarray:
        """Apply joint torques ``tau`` (nj, B) for one step to the copies where ``alive``; returns
        (B,) bool, the copies the engine itself failed on in that step."""


def witness_evaluate(
    engine,
    params: Float[ArrayLike, " *B P"],
    *,
    spec: WormSpec,
    layout: ControllerLayout,
    terrain: Terrain | float = 0.0,
    friction: float = 1.0,
    config: ObjectiveConfig | None = None,
    n_steps: int | None = None,
) -> Outcome:
    """Score controllers ``params`` (B, P) (or one, (P,)) in an outside engine; numpy
    :class:`Outcome` fields of shape (B,) (or scalars).

    ``engine`` is an :class:`Engine` holding one copy of ``spec`` on ``terrain`` per row, or a
    callable ``(terrain, copies) -> Engine`` that builds one.  ``terrain`` is a
    :class:`~snakejax.model.terrain.Terrain` or a slope ratio; ``n_steps`` defaults to the
    objective's horizon at the engine's step.
    """
    config = ObjectiveConfig() if config is None else config
    terrain = as_terrain(terrain)
    theta = np.asarray(layout.validate(params), np.float64)
    single = theta.ndim == 1
    theta = np.atleast_2d(theta)
    B = theta.shape[0]
    engine = engine if isinstance(engine, Engine) else engine(terrain, B)
    dt = float(engine.dt)
    n_steps = horizon_steps(config, dt) if n_steps is None else int(n_steps)
    if n_steps < 1:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps}")

    from ..engine.ground import ground_system  # the same System snakejax scores with

    f = jnp.result_type(float)
    system = ground_system(spec, ContactParams(friction=friction), terrain, f)
    prm = Params(system, 1)
    start = broadcast_state(initial_state(system), (B,))
    monitor = objective_monitor(system, jnp.asarray(theta, f), layout, config)

    def select(keep, new, old):
        return jax.tree_util.tree_map(lambda n, o: jnp.where(keep, n, o), new, old)

    @jax.jit
    def policy(fields, last, t, carry, alive):
        """Torques for the state read from the engine; a copy whose state went bad keeps its
        last good state and carry and gets no more steps."""
        state = State(time=t, anchor=start.anchor, **fields)
        tau, new_carry = monitor(t, state, Kinematics(prm, state), carry)
        ok = is_ok(prm, state) & alive
        return tau, select(ok, new_carry, carry), select(ok, fields, last), ok

    engine.reset(start)
    carry = monitor.init(start)
    alive = np.ones(B, bool)
    t_bad = np.full(B, np.inf)
    last = {k: np.asarray(v, f) for k, v in engine.read().items()}
    for k in range(n_steps + 1):  # the last pass only checks the final state
        t = jnp.asarray(start.time + k * dt)
        fields = {name: np.asarray(v, f) for name, v in engine.read().items()}
        tau, new_carry, last, ok = policy(fields, last, t, carry, jnp.asarray(alive))
        carry = carry if k == n_steps else new_carry  # the policy ran n_steps times, as in snakejax
        ok = np.asarray(ok)
        t_bad[alive & ~ok] = k * dt
        alive &= ok
        if k == n_steps or not alive.any():
            break
        failed = engine.step(np.asarray(tau, np.float64), alive.copy())
        t_bad[alive & failed] = (k + 1) * dt
        alive &= ~failed
    t_end = np.where(alive, start.time + k * dt, np.minimum(t_bad, k * dt))
    final = State(time=jnp.asarray(t_end, f), anchor=start.anchor, **last)
    outcome = measure(system, config, start, final, carry, jnp.asarray(~alive), jnp.asarray(t_bad, f))
    outcome = jax.tree_util.tree_map(np.asarray, outcome)
    return jax.tree_util.tree_map(lambda x: x[0], outcome) if single else outcome


def as_terrain(terrain) -> Terrain:
    """A :class:`Terrain`, or a slope ratio as a :class:`Plane`; one field (batch shape ())."""
    terrain = terrain if isinstance(terrain, Terrain) else Plane(terrain)
    if terrain.batch_shape != ():
        raise ValueError(f"a witness takes one terrain (batch shape ()), got batch {terrain.batch_shape}")
    return terrain


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """(B, 4) unit quaternions (w, x, y, z) → (B, 3, 3) rotations body → world."""
    w, x, y, z = np.asarray(q, np.float64).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)
