"""ODE as a witness: the worm rebuilt in the Open Dynamics Engine (the original study's engine),
driven and scored by snakejax's own code (:mod:`snakejax.witness.loop`).

The model (``ode_world.cc``, compiled at first use against the system's libode, Debian's
``libode-dev``, and cached like the kernel): the spec's boxes, masses (inertia m a²/6), hinges
(pitch or yaw, at ``hinge_height`` above the shared face centre), explicit viscous joint damping,
ODE's hinge stops at ±``joint_limit``; the ground: on a :class:`~snakejax.model.terrain.Plane`
the plane of its slope (box–plane contact, up to 4 points a box), on
:class:`~snakejax.model.terrain.Bumps` or a :class:`~snakejax.model.terrain.HeightField` an ODE
height field of ``Terrain.height`` sampled on a square grid about the origin
(:func:`snakejax.model.mjcf.terrain_hfield`, as MuJoCo's witness: spacing 0.05, half side 30
length units, :class:`OdeSetup`; no ground beyond it), which ODE interpolates linearly over two
triangles a cell (box–height-field contact: the first 16 points a box that ODE reports, box
corners under a triangle's plane, then grid points inside the box); with self-collision, box–box contact between
every non-adjacent pair (up to 8 points); ``dContactApprox1`` friction with μ; the big-matrix stepper
``dWorldStep`` (its solver messages, such as "LCP internal error", are counted by
:func:`solver_messages`, not printed).  Contacts are soft, each the spring-damper (k, c) of snakejax's laws at the
step h, ``ERP = h k / (h k + c)``, ``CFM = 1 / (h k + c)``: the ground's
:class:`~snakejax.model.system.ContactParams` (k = 5000, c = 35.4 per point, plane and height
field alike) and the segments' :class:`~snakejax.model.system.SelfContact` (k = 1e5, c = 158);
the solver, the contact points and the friction cone are ODE's own.  Other terrains are refused.
"""

from __future__ import annotations

import ctypes
import dataclasses
import functools
import math
import pathlib

import numpy as np
from jaxtyping import ArrayLike, Float

from ..control.controller import ControllerLayout
from ..model.mjcf import HField, terrain_hfield
from ..model.spec import WormSpec
from ..model.state import State
from ..model.system import ContactParams, SelfContact, make_system
from ..model.terrain import Bumps, HeightField, Plane, Terrain
from ..physics.kinematics import Kinematics
from ..physics.params import Params
from ..task.objective import ObjectiveConfig, Outcome
from .loop import Engine, quat_matrix, witness_evaluate

SOURCE = pathlib.Path(__file__).with_name("ode_world.cc")


class OdeUnavailable(RuntimeError):
    """ODE cannot be used here; the message is one line naming what is missing."""


class _Config(ctypes.Structure):
    _fields_ = [(n, ctypes.c_double) for n in (
        "n_segments", "side", "mass", "hinge_height", "joint_damping", "joint_limit", "stops", "self_collision",
        "mu", "ground_erp", "ground_cfm", "self_erp", "self_cfm", "gravity", "slope", "blowup_speed")]


@dataclasses.dataclass(frozen=True)
class OdeSetup:
    """How the worm is built and stepped in ODE.

    Attributes:
        dt: ODE's step (s).
        self_collision: non-adjacent segments collide.
        stops: ODE's hinge stops at ±``spec.joint_limit``.
        hfield_spacing: grid step of the height field sampled from a terrain with relief (length units).
        hfield_half_extent: the sampled square's half side about the origin (length units).
    """

    dt: float = 1e-3
    self_collision: bool = True
    stops: bool = True
    hfield_spacing: float = 0.05
    hfield_half_extent: float = 30.0

    def __post_init__(self):
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be positive and finite, got {self.dt!r}")


def erp_cfm(dt: float, k: float, c: float) -> tuple[float, float]:
    """ODE's soft-contact ERP and CFM equal to a spring k and damper c at step dt."""
    return dt * k / (dt * k + c), 1.0 / (dt * k + c)


@functools.lru_cache(maxsize=1)
def library() -> ctypes.CDLL:
    """The compiled ODE driver; :class:`OdeUnavailable` without a compiler or libode."""
    from ..kernel import build

    if not pathlib.Path("/usr/include/ode/ode.h").exists() and build.compiler() is None:
        raise OdeUnavailable("ODE needs a C++ compiler and libode-dev (apt-get install g++ libode-dev)")
    try:
        path = build.build(SOURCE.read_text(), libs=("-lode",))
    except build.KernelUnavailable as e:
        text = str(e)
        if "ode/ode.h" in text:
            raise OdeUnavailable("ODE headers not found (ode/ode.h): install libode-dev") from None
        if "cannot find -lode" in text or "cannot find -l ode" in text:  # the linker's words, not the command line
            raise OdeUnavailable("ODE library not found (libode.so): install libode-dev") from None
        raise OdeUnavailable(f"building the ODE driver failed: {text.splitlines()[0]}") from None
    lib = ctypes.CDLL(str(path))
    dbl, vp = ctypes.POINTER(ctypes.c_double), ctypes.c_void_p
    i32, f64 = ctypes.c_int, ctypes.c_double
    lib.ow_create.argtypes = [ctypes.POINTER(_Config), dbl, i32, dbl, i32, i32, f64, f64, f64]
    lib.ow_create.restype = vp
    lib.ow_destroy.argtypes, lib.ow_destroy.restype = [vp], None
    lib.ow_set_bodies.argtypes, lib.ow_set_bodies.restype = [vp, ctypes.c_int, dbl, dbl, dbl, dbl], None
    lib.ow_get.argtypes, lib.ow_get.restype = [vp, ctypes.c_int, dbl, dbl, dbl, dbl, dbl, dbl], None
    lib.ow_step.argtypes, lib.ow_step.restype = [vp, ctypes.c_int, dbl, ctypes.c_double], ctypes.c_int
    lib.ow_ground_ray.argtypes, lib.ow_ground_ray.restype = [vp, i32, f64, f64, f64, f64], f64
    lib.ow_messages.argtypes, lib.ow_messages.restype = [], ctypes.c_long
    if lib.ow_config_size() != ctypes.sizeof(_Config):
        raise OdeUnavailable("the ODE driver's layout does not match snakejax.witness.ode (stale build?)")
    return lib


def ode_unavailable() -> str | None:
    """None if ODE can be used here, else the one-line reason."""
    try:
        library()
    except OdeUnavailable as e:
        return str(e)
    return None


def solver_messages() -> int:
    """How many messages ODE's solver has sent in this process (0 if never built)."""
    return int(library().ow_messages()) if library.cache_info().currsize else 0


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def ode_ground(terrain: Terrain, setup: OdeSetup) -> HField | None:
    """None for a :class:`Plane` (ODE's plane of its slope), else the terrain sampled for ODE's height
    field; ``ValueError`` for a terrain ODE cannot take."""
    if isinstance(terrain, Plane):
        return None
    if isinstance(terrain, (Bumps, HeightField)):
        return terrain_hfield(terrain, half_extent=setup.hfield_half_extent, spacing=setup.hfield_spacing)
    raise ValueError(f"the ODE witness takes a Plane, Bumps or HeightField terrain, got {type(terrain).__name__}")


class OdeEngine(Engine):
    """B copies of the worm in ODE (one world each)."""

    def __init__(self, spec: WormSpec, terrain: Terrain, friction: float, setup: OdeSetup, copies: int,
                 contact: ContactParams | None = None, self_contact: SelfContact | None = None):
        self.hfield = ode_ground(terrain, setup)
        self.lib = library()
        self.spec, self.dt, self.copies = spec, float(setup.dt), int(copies)
        contact = ContactParams(friction=friction) if contact is None else contact
        self_contact = SelfContact() if self_contact is None else self_contact
        g_erp, g_cfm = erp_cfm(self.dt, float(contact.stiffness), float(contact.damping))
        s_erp, s_cfm = erp_cfm(self.dt, float(self_contact.stiffness), float(self_contact.damping))
        self.config = _Config(
            n_segments=spec.n_segments, side=spec.side, mass=spec.mass, hinge_height=spec.hinge_height,
            joint_damping=spec.joint_damping, joint_limit=spec.joint_limit, stops=float(setup.stops),
            self_collision=float(setup.self_collision), mu=friction, ground_erp=g_erp, ground_cfm=g_cfm,
            self_erp=s_erp, self_cfm=s_cfm, gravity=9.81,
            slope=float(terrain.slope) if self.hfield is None else 0.0, blowup_speed=200.0)
        axes = np.ascontiguousarray(np.asarray(spec.joint_axes, np.float64))
        if self.hfield is None:
            ground = (None, 0, 0, 0.0, 0.0, 0.0)
        else:
            heights = np.ascontiguousarray(self.hfield.heights, np.float64)
            ground = (_ptr(heights), *heights.shape, self.hfield.spacing, *self.hfield.centre)
        self.handle = self.lib.ow_create(ctypes.byref(self.config), _ptr(axes), self.copies, *ground)
        if not self.handle:
            raise ValueError("the ODE driver rejected the model (sizes out of range)")
        self.system = make_system(spec, dtype=np.float64)

    def __del__(self):
        if getattr(self, "handle", None):
            self.lib.ow_destroy(self.handle)
            self.handle = None

    def ground_height(self, x: float, y: float, top: float = 50.0, copy: int = 0) -> float:
        """Copy ``copy``'s ODE ground height under (x, y), by a ray cast straight down from z = ``top``
        (length units); NaN if the ray misses (off the height field)."""
        return float(self.lib.ow_ground_ray(self.handle, int(copy), float(x), float(y), float(top), 2.0 * abs(top) + 1e3))

    def reset(self, start: State) -> None:
        kin = Kinematics(Params(self.system, 1), start)
        nb = self.spec.n_segments
        R = np.asarray([[[np.asarray(kin.R[b][i][j], np.float64) for j in range(3)] for i in range(3)]
                        for b in range(nb)])  # (nb, 3, 3, B)
        p = np.asarray([[np.asarray(kin.p[b][i], np.float64) for i in range(3)] for b in range(nb)])  # (nb, 3, B)
        v = np.asarray([[np.asarray(kin.v[b][i], np.float64) for i in range(6)] for b in range(nb)])  # (nb, 6, B)
        for k in range(self.copies):
            Rk = np.ascontiguousarray(R[..., k])
            om = np.ascontiguousarray(np.einsum("bij,bj->bi", Rk, v[:, :3, k]))
            lin = np.ascontiguousarray(np.einsum("bij,bj->bi", Rk, v[:, 3:, k]))
            self.lib.ow_set_bodies(self.handle, k, _ptr(np.ascontiguousarray(p[..., k])), _ptr(Rk), _ptr(lin), _ptr(om))

    def read(self) -> dict[str, np.ndarray]:
        nj, B = self.spec.n_joints, self.copies
        pos, quat, v, om = np.zeros((B, 3)), np.zeros((B, 4)), np.zeros((B, 3)), np.zeros((B, 3))
        q, qd = np.zeros((B, nj)), np.zeros((B, nj))
        for k in range(B):
            self.lib.ow_get(self.handle, k, _ptr(pos[k]), _ptr(quat[k]), _ptr(v[k]), _ptr(om[k]), _ptr(q[k]),
                            _ptr(qd[k]))
        R = quat_matrix(quat)
        vel = np.concatenate([np.einsum("bji,bj->bi", R, om), np.einsum("bji,bj->bi", R, v)], 1)
        return dict(pos=pos.T, quat=quat.T, vel=vel.T, q=q.T, qd=qd.T)

    def step(self, tau: np.ndarray, alive: np.ndarray) -> np.ndarray:
        failed = np.zeros(self.copies, bool)
        for k in np.flatnonzero(alive):
            failed[k] = bool(self.lib.ow_step(self.handle, int(k), _ptr(np.ascontiguousarray(tau[:, k])), self.dt))
        return failed


def ode_evaluate(
    params: Float[ArrayLike, " *B P"],
    *,
    spec: WormSpec,
    layout: ControllerLayout,
    terrain: Terrain | float = 0.0,
    friction: float = 1.0,
    config: ObjectiveConfig | None = None,
    setup: OdeSetup | None = None,
    n_steps: int | None = None,
) -> Outcome:
    """Score controllers ``params`` (B, P) (or one, (P,)) in ODE; numpy :class:`Outcome` fields of
    shape (B,) (or scalars).  As :func:`snakejax.witness.mujoco.mujoco_evaluate`, on a plane, a bump field
    or a height field."""
    setup = OdeSetup() if setup is None else setup
    return witness_evaluate(lambda ground, copies: OdeEngine(spec, ground, friction, setup, copies), params, spec=spec,
                            layout=layout, terrain=terrain, friction=friction, config=config, n_steps=n_steps)
