"""The engine, one stage a module: trace-time algebra → the model's parameters → kinematics →
contact → dynamics → integrator → the step loop (:mod:`.simulate`); plus derived quantities.
Everything is batch-last and elementwise per candidate."""

from . import algebra
from .kinematics import Kinematics, forward_kinematics, initial_state
from .params import Params
from .quantities import center_of_mass, kinetic_energy, momentum, potential_energy, total_energy
from .simulate import DEFAULT_DT, Policy, TimeFunction, TorqueArray, Trajectory, simulate, step, step_with_depth

__all__ = [
    "DEFAULT_DT", "Kinematics", "Params", "Policy", "TimeFunction", "TorqueArray", "Trajectory", "algebra",
    "center_of_mass", "forward_kinematics", "initial_state", "kinetic_energy", "momentum", "potential_energy",
    "simulate", "step", "step_with_depth", "total_energy",
]
