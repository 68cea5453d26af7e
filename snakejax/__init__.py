"""snakejax: a differentiable, batched JAX simulator of a hinged worm that learns to crawl.

One engine, batch last (every array ``(..., *batch)``; a single worm is batch shape ``()``),
elementwise per candidate.  Read top-down, one stage a module:

* :mod:`snakejax.model` — the static :class:`WormSpec`, the traced :class:`System`
  (:func:`make_system`, :class:`ContactParams`), terrains (:class:`Terrain`: :class:`Plane`,
  seeded :class:`Bumps`, :class:`HeightField`), the batch-last :class:`State`, and the MJCF
  export for MuJoCo.
* :mod:`snakejax.physics` — the engine: trace-time ``algebra`` (folding scalar ops, barriers,
  the fast-math compile) → ``params`` (the model read at trace time) → ``kinematics`` →
  ``contact`` → ``dynamics`` (articulated-body algorithm) → ``integrator`` (semi-implicit
  Euler, RK4) → ``simulate`` (the one step loop: clock, blow-up freeze, recording,
  checkpointing); ``quantities`` (centre of mass, energy, momentum).
* :mod:`snakejax.control` — the tent-basis muscle controller and its flat layout and
  presets, the march/pause gait, controller files.
* :mod:`snakejax.kernel` — the fused CPU kernel: the scored rollout (and its
  value-and-gradient) lowered from its jaxpr to C++ over SIMD lanes, built on first use,
  called through ``jax.ffi``; ``evaluate`` runs it (pure-JAX fallback).
* :mod:`snakejax.task` — the original's objective (monitor, outcome, score), batched
  evaluation in fixed chunks, sharding over devices, gradients, chaos diagnostics.
* :mod:`snakejax.search` — problems, budgets and results, restart / Metropolis annealing
  (ask/tell), the library optimizers (optimistix, jaxopt, optax, evosax), smoothing, the
  evaluation ledger.
* :mod:`snakejax.viz` — side views, GIFs and figures of scored rollouts.
* :mod:`snakejax.train` — the main job (``snakejax train``); :mod:`snakejax.cli` — the commands.
"""

from .control import files as controller_files
from .control.controller import ControllerLayout, TentController, lee2009, tent_basis
from .control.files import SavedController, load_controller, resolve_controller, save_controller
from .control.gait import GaitConfig, MarchPause
from .model.spec import WormSpec
from .model.state import State, broadcast_state, check_state
from .model.system import ContactParams, System, make_system
from .model.terrain import Bumps, HeightField, Plane, Terrain, make_terrain
from .physics import algebra
from .physics.kinematics import Kinematics, forward_kinematics, initial_state
from .physics.quantities import center_of_mass, kinetic_energy, momentum, potential_energy, total_energy
from .physics.simulate import DEFAULT_DT, Policy, TimeFunction, TorqueArray, Trajectory, simulate, step
from .search import anneal, optimize, smoothing
from .search.ledger import Ledger
from .search.problem import CostModel, Problem, Result
from .task import chaos, gradients, sharding
from .task.evaluate import evaluate
from .task.gradients import rollout_value_and_grad
from .task.objective import ObjectiveConfig, Outcome, horizon_steps, rollout

__version__ = "0.1.0"

__all__ = [
    "DEFAULT_DT",
    "ContactParams",
    "ControllerLayout",
    "CostModel",
    "GaitConfig",
    "Kinematics",
    "Ledger",
    "MarchPause",
    "ObjectiveConfig",
    "Outcome",
    "Plane",
    "Bumps",
    "HeightField",
    "make_terrain",
    "Policy",
    "Problem",
    "Result",
    "SavedController",
    "State",
    "System",
    "TentController",
    "Terrain",
    "TimeFunction",
    "TorqueArray",
    "Trajectory",
    "WormSpec",
    "algebra",
    "anneal",
    "broadcast_state",
    "center_of_mass",
    "chaos",
    "check_state",
    "controller_files",
    "evaluate",
    "forward_kinematics",
    "gradients",
    "horizon_steps",
    "initial_state",
    "kinetic_energy",
    "lee2009",
    "load_controller",
    "make_system",
    "momentum",
    "optimize",
    "potential_energy",
    "resolve_controller",
    "rollout",
    "rollout_value_and_grad",
    "save_controller",
    "sharding",
    "simulate",
    "smoothing",
    "step",
    "tent_basis",
    "total_energy",
]
