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
"""

from .integrate import DEFAULT_DT, Policy, TimeFunction, TorqueArray, Trajectory, simulate, step
from .model import ContactParams, System, make_system
from .quantities import center_of_mass, kinetic_energy, momentum, potential_energy, total_energy
from .spec import WormSpec
from .state import State, check_state, initial_state
from .terrain import Plane, Terrain

__version__ = "0.1.0"

__all__ = [
    "DEFAULT_DT",
    "ContactParams",
    "Plane",
    "Policy",
    "State",
    "System",
    "Terrain",
    "TimeFunction",
    "TorqueArray",
    "Trajectory",
    "WormSpec",
    "center_of_mass",
    "check_state",
    "initial_state",
    "kinetic_energy",
    "make_system",
    "momentum",
    "potential_energy",
    "simulate",
    "step",
    "total_energy",
]
