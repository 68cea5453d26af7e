"""Figures of a training run: learning curve, muscle control functions, gait and GIF."""

from __future__ import annotations

import pathlib
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..control.controller import ControllerLayout
from ..engine.evaluate import evaluate_trajectory
from ..model.spec import WormSpec
from ..model.terrain import Terrain
from ..physics.simulate import DEFAULT_DT
from ..task.objective import ObjectiveConfig
from ..task.phases import GaitPhases, gait_phases
from .render import _mpl, gait_figure, save_gif


def learning_curve(history: list[dict], path=None):
    """Best score and population mean ± std against iteration (and evaluations on top)."""
    plt = _mpl()
    it = np.array([r["iteration"] for r in history])
    best = np.array([r["best_speed"] for r in history])
    mean = np.array([r["population_mean"] for r in history])
    std = np.array([r["population_std"] for r in history])
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.fill_between(it, mean - std, mean + std, color="C1", alpha=0.2, label="population mean ± std")
    ax.plot(it, mean, color="C1", lw=1)
    ax.plot(it, best, color="C0", lw=2, label="best so far")
    ax.axhline(0.52, color="0.5", ls="--", lw=1, label="original (ODE), 0.52")
    ax.set_xlabel("iteration")
    ax.set_ylabel("forward speed (length units / s)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    if history:
        ax.set_title(f"learning curve: {history[-1]['evaluations']} evaluations")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def control_functions(theta, layout: ControllerLayout, path=None):
    """Each muscle's open-loop torque τ_k(t) over one period (steering feedback not shown), with
    its tent weights as dots (a travelling wave: the one shared profile, on muscle 1)."""
    plt = _mpl()
    ctrl = layout.unflatten(jnp.asarray(theta, jnp.float32))
    T = float(theta[layout.period_index])
    t = np.linspace(0.0, T, 400)
    tau = np.asarray(jax.vmap(ctrl.muscle_torques)(jnp.asarray(t, jnp.float32)))
    fig, ax = plt.subplots(figsize=(6.5, 4))
    nodes = np.arange(layout.n_nodes) * T / layout.n_nodes
    profiles = np.asarray(theta[: layout.n_weights]).reshape(-1, layout.n_nodes)
    for k in range(layout.n_muscles):
        ax.plot(t, tau[:, k], label=f"muscle {k + 1}", color=f"C{k % 10}")
        if k < len(profiles):
            ax.plot(nodes, layout.amplitude * (profiles[k] - 0.5), "o", ms=3, color=f"C{k % 10}")
    ax.set_xlabel("time within the period (s)")
    ax.set_ylabel("muscle torque (mass·length²/s²)")
    lag = f", wave lag {float(theta[layout.period_index + 1]):.3f} cycles per muscle" if layout.wave else ""
    ax.set_title(f"control functions (period {T:.3f} s{lag})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


class ScoredGait(NamedTuple):
    """A scored march/pause rollout, ready to draw (:func:`scored_gait`).

    Attributes:
        system: the model it ran on.
        outcome: its :class:`~snakejax.task.objective.Outcome` (the score).
        states: the frames, one every ``frame_dt`` (a :class:`~snakejax.model.state.State`
            whose batch axis is time).
        frame_dt: the frames' spacing (s), a multiple of the step.
        phases: the march/pause phases of every step (:class:`~snakejax.task.phases.GaitPhases`).
    """

    system: object
    outcome: object
    states: object
    frame_dt: float
    phases: GaitPhases


def scored_gait(theta, layout: ControllerLayout, spec: WormSpec, objective: ObjectiveConfig, terrain=0.0,
                friction=None, dt=DEFAULT_DT, dtype="float32", frame_dt=0.04) -> ScoredGait:
    """The scored march/pause motion of ``theta`` with its march/pause phases.

    ``terrain`` is a :class:`~snakejax.model.terrain.Terrain` or a plane's slope ratio.

    Runs :func:`snakejax.engine.evaluate.evaluate_trajectory`, i.e. the evaluation's own batched
    step loop, so the picture is the rollout that produced the score (a re-simulation
    compiled differently would, through the chaos, end elsewhere).  The states are recorded
    at every step, so that :func:`~snakejax.task.phases.gait_phases` replays the gait's
    switching exactly (each pause ends at a step, when the body is straight or on the
    timer); the frames are every ``round(frame_dt / dt)``-th of them.
    """
    ground = dict(terrain=terrain) if isinstance(terrain, Terrain) else dict(slope=float(terrain))
    system, outcome, every = evaluate_trajectory(
        theta, frame_dt=dt, spec=spec, friction=friction, dt=dt, config=objective,
        layout=layout, dtype=dtype, **ground,
    )
    if bool(outcome.blew_up):
        raise FloatingPointError("the gait's simulation blew up; nothing to draw")
    phases = gait_phases(objective, every)
    k = max(1, int(round(frame_dt / dt)))
    states = jax.tree_util.tree_map(lambda x: x[..., ::k], every)
    return ScoredGait(system, outcome, states, k * dt, phases)


def gait_trajectory(theta, layout: ControllerLayout, spec: WormSpec, objective: ObjectiveConfig, terrain=0.0,
                    friction=None, dt=DEFAULT_DT, dtype="float32", frame_dt=0.04):
    """The scored march/pause motion of ``theta``: (system, outcome, recorded states, frame dt).

    The first four fields of :func:`scored_gait` (which also gives the march/pause phases).
    """
    return tuple(scored_gait(theta, layout, spec, objective, terrain, friction, dt, dtype, frame_dt)[:4])


def gait_artifacts(theta, layout, spec, objective, config, out):
    """Write ``gait.png`` and ``gait.gif`` for ``theta`` into ``out``."""
    plt = _mpl()
    out = pathlib.Path(out)
    system, outcome, states, frame_dt, phases = scored_gait(
        theta, layout, spec, objective, config.terrain_for(config.slope), config.friction, config.dt, config.dtype
    )
    title = f"learned gait (march/pause): score {float(outcome.score):.3f} units/s over {float(outcome.time):.2f} s"
    fig = gait_figure(system, states, out / "gait.png", n_snapshots=8, title=title, phases=phases, outcome=outcome)
    plt.close(fig)
    save_gif(system, states, out / "gait.gif", fps=int(round(1 / frame_dt)), max_frames=240)
