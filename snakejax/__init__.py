"""snakejax: a differentiable, batched JAX simulator of a hinged worm that learns to crawl.

Read top-down:

* :mod:`snakejax.spec` — :class:`WormSpec`, the static worm (counts, geometry, muscles).
* :mod:`snakejax.terrain` — :class:`Plane` (slope ratio s) behind a height/normal interface.
* :mod:`snakejax.model` — :class:`System`, the traced model, and :class:`ContactParams`.
* :mod:`snakejax.state` — :class:`State` (floating base + hinges) and :func:`initial_state`.
* :mod:`snakejax.spatial` — rotations and spatial-vector algebra.
* :mod:`snakejax.kinematics` — forward kinematics.
* :mod:`snakejax.contact` — penalty ground contact and friction.
* :mod:`snakejax.dynamics` — articulated-body forward dynamics.
* :mod:`snakejax.integrate` — :func:`step`, :func:`simulate` and torque programs.
* :mod:`snakejax.quantities` — centre of mass, energy, momentum.
* :mod:`snakejax.controller` — the tent-basis muscle controller, its flat parameter layout
  and the ``lee2009`` preset.
* :mod:`snakejax.gait` — the march/pause gait policy and its pause controllers.
* :mod:`snakejax.objective` — the original's objective (forward speed, zero if fallen) and
  its smooth surrogate.
* :mod:`snakejax.soa` — the same step, rollout and objective written batch-last
  (structure of arrays, candidates on the last axis): the fast engine behind ``evaluate``.
* :mod:`snakejax.sharding` — the candidate axis sharded over devices (``jax.sharding``).
* :mod:`snakejax.evaluate` — batched, cached evaluation of many controllers.
* :mod:`snakejax.controller_io` — controller JSON files.
* :mod:`snakejax.evaluate_cli` — the ``snakejax evaluate`` command.
* :mod:`snakejax.gradients` — value-and-gradient of the objective wrt the controller
  parameters: reverse mode with checkpointing, forward mode over the parameter directions,
  and their measured costs.
* :mod:`snakejax.smoothing` — the Gaussian-smoothed objective and its first-order
  (per-sample gradient) and zeroth-order (antithetic Gaussian) gradient estimators.
* :mod:`snakejax.optimize` — optimistix / jaxopt / optax / evosax / annealing wrappers on a
  common budget in simulated steps, multi-start with ``vmap``, one :class:`Result` record.
* :mod:`snakejax.ledger` — a compiled-once, host-evaluated objective that records and
  charges every evaluation (the comparison's bookkeeping).
* :mod:`snakejax.chaos` — tangent growth, finite-time Lyapunov exponents, 1-D slices.
"""

from . import chaos, gradients, optimize, sharding, smoothing, soa
from .controller import ControllerLayout, TentController, lee2009, tent_basis
from .controller_io import SavedController, load_controller, resolve_controller, save_controller
from .evaluate import evaluate
from .gait import GaitConfig, MarchPause
from .gradients import rollout_value_and_grad
from .integrate import DEFAULT_DT, Policy, TimeFunction, TorqueArray, Trajectory, simulate, step
from .ledger import Ledger
from .model import ContactParams, System, make_system
from .objective import ObjectiveConfig, Outcome, horizon_steps, rollout
from .optimize import CostModel, Problem, Result
from .quantities import center_of_mass, kinetic_energy, momentum, potential_energy, total_energy
from .spec import WormSpec
from .state import State, check_state, initial_state
from .terrain import Plane, Terrain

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
