"""snakejax: a differentiable, batched JAX simulator of a hinged worm that learns to crawl.

One engine, batch last (every array ``(..., *batch)``; a single worm is batch shape ``()``),
elementwise per candidate.  Read top-down, one stage a module:

* :mod:`snakejax.model` — the static :class:`WormSpec`, the traced :class:`System`
  (:func:`make_system`, :class:`ContactParams`), terrains (:class:`Terrain`: :class:`Plane`,
  seeded :class:`Bumps`, :class:`HeightField`), model variations (:class:`ModelVariation`
  factors per candidate, drawn from :class:`ModelRanges`), the batch-last :class:`State`, and
  the MJCF export for MuJoCo.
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
* :mod:`snakejax.task` — the original's objective (monitor, outcome, score), the gait's
  phases, chaos diagnostics, the solidity audit.
* :mod:`snakejax.engine` — the one place that runs a batch: it chooses the fused kernel or the
  JAX engine, splits the batch into chunks, devices and processes, and checks the inputs at the
  boundary (``evaluate``, ``evaluate_trajectory``, ``gradients``).
* :mod:`snakejax.witness` — the outside engines (MuJoCo, ODE) driven by the task's own gait
  code and scored by its objective.
* :mod:`snakejax.search` — problems, budgets and results, restart / Metropolis annealing
  (ask/tell), the library optimizers (optimistix, jaxopt, optax, evosax), smoothing, the
  evaluation ledger.
* :mod:`snakejax.viz` — side views, GIFs and figures of scored rollouts, and the interactive
  3D page (``snakejax view``).
* :mod:`snakejax.run` — a training run: the plan (:class:`TrainConfig`), the scorer, checkpoints,
  the locked run folder, progress and the loop; :mod:`snakejax.train` gathers it as the main job
  (``snakejax train``); :mod:`snakejax.cli` — the commands.

Imports are lazy (:pep:`562`): ``import snakejax`` loads nothing heavy, and each name below is
imported from its stage on first use, so the command line's ``--help`` starts without jax.
``snakejax.train`` is the :mod:`snakejax.train` module, callable as its
:func:`~snakejax.train.train` (``snakejax.train(TrainConfig(...), "runs/x")``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

_EXPORTS: dict[str, tuple[str, str | None]] = {
    "controller_files": ("control.files", None),
    "ControllerLayout": ("control.controller", "ControllerLayout"),
    "TentController": ("control.controller", "TentController"),
    "lee2009": ("control.controller", "lee2009"),
    "tent_basis": ("control.controller", "tent_basis"),
    "SavedController": ("control.files", "SavedController"),
    "load_controller": ("control.files", "load_controller"),
    "resolve_controller": ("control.files", "resolve_controller"),
    "save_controller": ("control.files", "save_controller"),
    "GaitConfig": ("control.gait", "GaitConfig"),
    "MarchPause": ("control.gait", "MarchPause"),
    "WormSpec": ("model.spec", "WormSpec"),
    "State": ("model.state", "State"),
    "broadcast_state": ("model.state", "broadcast_state"),
    "check_state": ("model.state", "check_state"),
    "ContactParams": ("model.system", "ContactParams"),
    "SelfContact": ("model.system", "SelfContact"),
    "System": ("model.system", "System"),
    "make_system": ("model.system", "make_system"),
    "Bumps": ("model.terrain", "Bumps"),
    "HeightField": ("model.terrain", "HeightField"),
    "Plane": ("model.terrain", "Plane"),
    "Terrain": ("model.terrain", "Terrain"),
    "make_terrain": ("model.terrain", "make_terrain"),
    "ModelRanges": ("model.variation", "ModelRanges"),
    "ModelVariation": ("model.variation", "ModelVariation"),
    "SHIPPED_RANGES": ("model.variation", "SHIPPED_RANGES"),
    "algebra": ("physics.algebra", None),
    "Kinematics": ("physics.kinematics", "Kinematics"),
    "forward_kinematics": ("physics.kinematics", "forward_kinematics"),
    "initial_state": ("physics.kinematics", "initial_state"),
    "center_of_mass": ("physics.quantities", "center_of_mass"),
    "kinetic_energy": ("physics.quantities", "kinetic_energy"),
    "momentum": ("physics.quantities", "momentum"),
    "potential_energy": ("physics.quantities", "potential_energy"),
    "total_energy": ("physics.quantities", "total_energy"),
    "DEFAULT_DT": ("physics.simulate", "DEFAULT_DT"),
    "Policy": ("physics.simulate", "Policy"),
    "TimeFunction": ("physics.simulate", "TimeFunction"),
    "TorqueArray": ("physics.simulate", "TorqueArray"),
    "Trajectory": ("physics.simulate", "Trajectory"),
    "simulate": ("physics.simulate", "simulate"),
    "step": ("physics.simulate", "step"),
    "anneal": ("search.anneal", None),
    "optimize": ("search.optimize", None),
    "smoothing": ("search.smoothing", None),
    "Ledger": ("search.ledger", "Ledger"),
    "CostModel": ("search.problem", "CostModel"),
    "Problem": ("search.problem", "Problem"),
    "Result": ("search.problem", "Result"),
    "chaos": ("task.chaos", None),
    "gradients": ("engine.gradients", None),
    "sharding": ("engine.sharding", None),
    "evaluate": ("engine.evaluate", "evaluate"),
    "rollout_value_and_grad": ("engine.gradients", "rollout_value_and_grad"),
    "ObjectiveConfig": ("task.objective", "ObjectiveConfig"),
    "Outcome": ("task.objective", "Outcome"),
    "horizon_steps": ("task.objective", "horizon_steps"),
    "rollout": ("task.objective", "rollout"),
    "show_view": ("viz.view", "show"),
    "write_view": ("viz.view", "write_view"),
    "TrainConfig": ("train", "TrainConfig"),
    "train": ("train", None),
}

if TYPE_CHECKING:  # the names, for type checkers and editors
    from .control import files as controller_files
    from .control.controller import ControllerLayout, TentController, lee2009, tent_basis
    from .control.files import SavedController, load_controller, resolve_controller, save_controller
    from .control.gait import GaitConfig, MarchPause
    from .engine import gradients, sharding
    from .engine.evaluate import evaluate
    from .engine.gradients import rollout_value_and_grad
    from .model.spec import WormSpec
    from .model.state import State, broadcast_state, check_state
    from .model.system import ContactParams, SelfContact, System, make_system
    from .model.terrain import Bumps, HeightField, Plane, Terrain, make_terrain
    from .model.variation import SHIPPED_RANGES, ModelRanges, ModelVariation
    from .physics import algebra
    from .physics.kinematics import Kinematics, forward_kinematics, initial_state
    from .physics.quantities import center_of_mass, kinetic_energy, momentum, potential_energy, total_energy
    from .physics.simulate import DEFAULT_DT, Policy, TimeFunction, TorqueArray, Trajectory, simulate, step
    from .search import anneal, optimize, smoothing
    from .search.ledger import Ledger
    from .search.problem import CostModel, Problem, Result
    from .task import chaos
    from .task.objective import ObjectiveConfig, Outcome, horizon_steps, rollout
    from .train import TrainConfig
    from .viz.view import show as show_view
    from .viz.view import write_view


_STAGES = ("model", "physics", "control", "kernel", "task", "engine", "witness", "search", "viz", "run", "cli")


def __getattr__(name: str):
    if name in _STAGES:  # ``snakejax.physics`` etc. without importing them first
        return importlib.import_module(f"{__name__}.{name}")
    try:
        module, attr = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'snakejax' has no attribute {name!r}") from None
    mod = importlib.import_module(f"{__name__}.{module}")
    value = mod if attr is None else getattr(mod, attr)
    if name != "train":  # snakejax.train stays the (callable) submodule the import system binds
        globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS) | set(_STAGES))


__all__ = [
    "DEFAULT_DT",
    "ContactParams",
    "ControllerLayout",
    "CostModel",
    "GaitConfig",
    "Kinematics",
    "Ledger",
    "MarchPause",
    "ModelRanges",
    "ModelVariation",
    "ObjectiveConfig",
    "Outcome",
    "Plane",
    "Bumps",
    "HeightField",
    "make_terrain",
    "Policy",
    "Problem",
    "Result",
    "SHIPPED_RANGES",
    "SavedController",
    "SelfContact",
    "State",
    "System",
    "TentController",
    "Terrain",
    "TimeFunction",
    "TorqueArray",
    "Trajectory",
    "TrainConfig",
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
    "train",
    "show_view",
    "write_view",
]
