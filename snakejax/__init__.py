"""snakejax: a differentiable, batched JAX simulator of a hinged worm that learns to crawl.

Read top-down:

* :mod:`snakejax.model.spec` — :class:`WormSpec`, the static worm (counts, geometry, muscles).
* :mod:`snakejax.model.terrain` — :class:`Plane` (slope ratio s) behind a height/normal interface.
* :mod:`snakejax.model.system` — :class:`System`, the traced model, and :class:`ContactParams`.
* :mod:`snakejax.model.state` — :class:`State` (floating base + hinges) and :func:`initial_state`.
* :mod:`snakejax.physics.spatial` — rotations and spatial-vector algebra.
* :mod:`snakejax.physics.kinematics` — forward kinematics.
* :mod:`snakejax.physics.contact` — penalty ground contact and friction.
* :mod:`snakejax.physics.dynamics` — articulated-body forward dynamics.
* :mod:`snakejax.physics.integrator` — :func:`step`, :func:`simulate` and torque programs.
* :mod:`snakejax.physics.quantities` — centre of mass, energy, momentum.
* :mod:`snakejax.control.controller` — the tent-basis muscle controller, its flat parameter layout
  and the ``lee2009`` preset.
* :mod:`snakejax.control.gait` — the march/pause gait policy and its pause controllers.
* :mod:`snakejax.task.objective` — the original's objective (forward speed, zero if fallen) and
  its smooth surrogate.
* :mod:`snakejax.physics.soa` — the same step, rollout and objective written batch-last
  (structure of arrays, candidates on the last axis): the fast engine behind ``evaluate``.
* :mod:`snakejax.task.sharding` — the candidate axis sharded over devices (``jax.sharding``).
* :mod:`snakejax.task.evaluate` — batched, cached evaluation of many controllers.
* :mod:`snakejax.control.files` — controller JSON files.
* :mod:`snakejax.cli.evaluate` — the ``snakejax evaluate`` command.
* :mod:`snakejax.task.gradients` — value-and-gradient of the objective wrt the controller
  parameters: reverse mode with checkpointing, forward mode over the parameter directions,
  and their measured costs.
* :mod:`snakejax.search.smoothing` — the Gaussian-smoothed objective and its first-order
  (per-sample gradient) and zeroth-order (antithetic Gaussian) gradient estimators.
* :mod:`snakejax.search.optimize` — optimistix / jaxopt / optax / evosax / annealing wrappers on a
  common budget in simulated steps, multi-start with ``vmap``, one :class:`Result` record.
* :mod:`snakejax.search.ledger` — a compiled-once, host-evaluated objective that records and
  charges every evaluation (the comparison's bookkeeping).
* :mod:`snakejax.task.chaos` — tangent growth, finite-time Lyapunov exponents, 1-D slices.
"""

from .control.controller import ControllerLayout, TentController, lee2009, tent_basis
from .control.files import SavedController, load_controller, resolve_controller, save_controller
from .control.gait import GaitConfig, MarchPause
from .model.spec import WormSpec
from .model.state import State, check_state, initial_state
from .model.system import ContactParams, System, make_system
from .model.terrain import Plane, Terrain
from .physics import soa
from .physics.integrator import DEFAULT_DT, Policy, TimeFunction, TorqueArray, Trajectory, simulate, step
from .physics.quantities import center_of_mass, kinetic_energy, momentum, potential_energy, total_energy
from .search import anneal, optimize, smoothing
from .search.ledger import Ledger
from .search.optimize import CostModel, Problem, Result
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
    "Ledger",
    "MarchPause",
    "ObjectiveConfig",
    "Outcome",
    "Plane",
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
    "center_of_mass",
    "chaos",
    "check_state",
    "evaluate",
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
    "simulate",
    "sharding",
    "smoothing",
    "soa",
    "step",
    "tent_basis",
    "total_energy",
]
