"""MuJoCo as a witness: the worm rebuilt in MuJoCo, driven and scored by snakejax's own code.

The worm is rebuilt from its :class:`~snakejax.model.spec.WormSpec`
(:func:`snakejax.model.mjcf.worm_mjcf`): the same boxes, masses, hinges (pitch or yaw) and joint
damping, the ground as a plane at the terrain's slope or a height field sampled from the
terrain, MuJoCo's own joint-limit constraint at ±``joint_limit``, and non-adjacent segments
colliding as boxes.  Contact, stops and friction are then MuJoCo's, not snakejax's: that is
the point of a witness.  The step loop and the scoring are :mod:`snakejax.witness.loop`'s.

MuJoCo's state ↔ snakejax's: free joint ``qpos = [x, y, z, qw, qx, qy, qz]`` (base COM,
body→world quaternion), ``qvel = [v_world, ω_body, q̇]``; snakejax's base velocity is
``[ω_body; R0ᵀ v_world]``.  MuJoCo's bad-acceleration warning (after which it resets the data)
counts as a blow-up.

Contact models (:data:`CONTACTS`): ``"default"`` is MuJoCo's default soft contact
(``solref = (0.02 s, 1)``), ``"stiff"`` a contact time constant of 5 ms (``solref = (0.005, 1)``).
"""


from __future__ import annotations

import dataclasses
import math

import numpy as np
from jaxtyping import ArrayLike, Float

from ..control.controller import ControllerLayout
from ..model.mjcf import load_hfield, terrain_hfield, worm_mjcf
from ..model.spec import WormSpec
from ..model.state import State
from ..model.terrain import Plane, Terrain
from ..physics.simulate import DEFAULT_DT
from ..task.objective import ObjectiveConfig, Outcome
from .loop import Engine, quat_matrix, witness_evaluate

CONTACTS = {"default": None, "stiff": (0.005, 1.0)}
"""MuJoCo contact models by name → ``solref`` (None: MuJoCo's default)."""


@dataclasses.dataclass(frozen=True)
class MujocoSetup:
    """How the worm is built and stepped in MuJoCo.

    Attributes:
        contact: a name of :data:`CONTACTS`.
        integrator: MuJoCo's integrator (``"implicitfast"``, ``"Euler"``, ``"RK4"``).
        dt: MuJoCo's step (s).
        self_collision: non-adjacent segments collide.
        joint_ranges: MuJoCo's limit constraint at ±``spec.joint_limit``.
        hfield_spacing: grid step of a height field sampled from a terrain with relief.
        hfield_half_extent: the sampled square's half side about the start (length units).
    """

    contact: str = "default"
    integrator: str = "implicitfast"
    dt: float = DEFAULT_DT
    self_collision: bool = True
    joint_ranges: bool = True
    hfield_spacing: float = 0.05
    hfield_half_extent: float = 30.0

    def __post_init__(self):
        if self.contact not in CONTACTS:
            raise ValueError(f"contact must be one of {list(CONTACTS)}, got {self.contact!r}")
        if self.integrator not in ("implicitfast", "implicit", "Euler", "RK4"):
            raise ValueError(f"integrator must be implicitfast, implicit, Euler or RK4, got {self.integrator!r}")
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be positive and finite, got {self.dt!r}")


def _import_mujoco():
    try:
        import mujoco
    except ImportError:  # pragma: no cover - mujoco is a core dependency
        raise ImportError("the MuJoCo witness needs the mujoco package: pip install mujoco") from None
    return mujoco


def mujoco_model(spec: WormSpec, terrain: Terrain, friction: float, setup: MujocoSetup):
    """The compiled ``MjModel`` of ``spec`` on ``terrain`` (a plane's slope or a sampled relief)."""
    mujoco = _import_mujoco()
    slope, hfield = 0.0, None
    if isinstance(terrain, Plane):
        slope = float(terrain.slope)
    else:
        hfield = terrain_hfield(terrain, half_extent=setup.hfield_half_extent, spacing=setup.hfield_spacing)
    xml = worm_mjcf(spec, setup.dt, ground=True, integrator=setup.integrator, friction=friction, slope=slope,
                    hfield=hfield, joint_ranges=setup.joint_ranges, self_collision=setup.self_collision,
                    solref=CONTACTS[setup.contact])
    model = mujoco.MjModel.from_xml_string(xml)
    if hfield is not None:
        load_hfield(model, hfield)
    return model


class MujocoEngine(Engine):
    """B copies of the worm in MuJoCo (one ``MjData`` each, one shared ``MjModel``)."""

    def __init__(self, spec: WormSpec, terrain: Terrain, friction: float, setup: MujocoSetup, copies: int):
        self.mujoco = _import_mujoco()
        self.model = mujoco_model(spec, terrain, friction, setup)
        if self.model.nu != spec.n_joints:
            raise AssertionError(f"the MuJoCo model has {self.model.nu} motors for {spec.n_joints} joints")
        self.datas = [self.mujoco.MjData(self.model) for _ in range(copies)]
        self.dt = setup.dt
        self._bad_qacc = int(self.mujoco.mjtWarning.mjWARN_BADQACC)

    def reset(self, start: State) -> None:
        pos, quat, vel = np.asarray(start.pos, float), np.asarray(start.quat, float), np.asarray(start.vel, float)
        q, qd = np.asarray(start.q, float), np.asarray(start.qd, float)
        R = quat_matrix(quat.T)
        for i, d in enumerate(self.datas):
            d.qpos[:3], d.qpos[3:7], d.qpos[7:] = pos[:, i], quat[:, i], q[:, i]
            d.qvel[:3], d.qvel[3:6], d.qvel[6:] = R[i] @ vel[3:, i], vel[:3, i], qd[:, i]
            self.mujoco.mj_forward(self.model, d)

    def read(self) -> dict[str, np.ndarray]:
        qpos = np.stack([d.qpos for d in self.datas])  # (B, 7 + nj)
        qvel = np.stack([d.qvel for d in self.datas])  # (B, 6 + nj): [v_world, ω_body, qd]
        v_body = np.einsum("bji,bj->bi", quat_matrix(qpos[:, 3:7]), qvel[:, :3])
        return dict(pos=qpos[:, :3].T, quat=qpos[:, 3:7].T, vel=np.concatenate([qvel[:, 3:6], v_body], 1).T,
                    q=qpos[:, 7:].T, qd=qvel[:, 6:].T)

    def step(self, tau: np.ndarray, alive: np.ndarray) -> np.ndarray:
        failed = np.zeros(len(self.datas), bool)
        for i in np.flatnonzero(alive):
            d = self.datas[i]
            d.ctrl[:] = tau[:, i]
            self.mujoco.mj_step(self.model, d)
            failed[i] = d.warning[self._bad_qacc].number > 0  # MuJoCo reset the data
        return failed


def mujoco_evaluate(
    params: Float[ArrayLike, " *B P"],
    *,
    spec: WormSpec,
    layout: ControllerLayout,
    terrain: Terrain | float = 0.0,
    friction: float = 1.0,
    config: ObjectiveConfig | None = None,
    setup: MujocoSetup | None = None,
    n_steps: int | None = None,
) -> Outcome:
    """Score controllers ``params`` (B, P) (or one, (P,)) in MuJoCo; numpy :class:`Outcome`
    fields of shape (B,) (or scalars).

    Each row is one copy, stepped from the straight worm of
    :func:`~snakejax.physics.kinematics.initial_state` on ``terrain`` (a
    :class:`~snakejax.model.terrain.Terrain` or a slope ratio) for ``n_steps`` MuJoCo steps
    (default: the objective's horizon at ``setup.dt``).  Torques come from the objective's own
    policy evaluated in the precision JAX is set to.
    """
    setup = MujocoSetup() if setup is None else setup
    return witness_evaluate(lambda ground, copies: MujocoEngine(spec, ground, friction, setup, copies), params, spec=spec,
                            layout=layout, terrain=terrain, friction=friction, config=config, n_steps=n_steps)
