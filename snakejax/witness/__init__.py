"""Outside engines as witnesses: the worm rebuilt in MuJoCo and in ODE, driven every step by
snakejax's own gait code and scored by snakejax's own objective.

* :mod:`snakejax.witness.loop` — the engine-agnostic step loop and scoring;
* :mod:`snakejax.witness.mujoco` — MuJoCo (default and stiff contact, self-collision, joint ranges,
  planes and height fields);
* :mod:`snakejax.witness.ode` — ODE, the original study's engine (box–box self-collision, stops,
  planes), built from C source at first use against the system's libode.
"""

from .loop import Engine, witness_evaluate
from .mujoco import CONTACTS, MujocoSetup, mujoco_evaluate

__all__ = ["CONTACTS", "Engine", "MujocoSetup", "mujoco_evaluate", "witness_evaluate"]
