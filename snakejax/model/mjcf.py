"""The worm as a MuJoCo MJCF model (the witness engine, the reference test and the benchmark).

Nested bodies, segment i's frame at its centre of mass, a free joint on segment 0, one hinge
per joint at the spec's hinge point and axis (pitch or yaw, whatever ``spec.joint_axes``
says), box geoms of the spec's mass (a solid cube of side a has inertia m a²/6 about every
centre axis, exactly snakejax's), the spec's joint damping, one motor (gear 1) per hinge.

Options for the witness (:mod:`snakejax.task.witness`):

* ``ground``: a plane, tilted to the terrain's slope (rise per unit +x), or, for a terrain
  with relief, a MuJoCo height field sampled from ``Terrain.height`` on a grid
  (:func:`terrain_hfield`; its samples go into the compiled model with :func:`load_hfield`).
* ``joint_ranges``: MuJoCo's own limit constraint at ±``spec.joint_limit`` on every hinge.
* ``self_collision``: non-adjacent segments collide (box–box); hinged neighbours never do.
* ``solref``: MuJoCo's contact softness ``(time constant s, damping ratio)`` on every geom;
  ``None`` keeps MuJoCo's default (0.02, 1).

Needs no MuJoCo import itself.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .spec import WormSpec


@dataclasses.dataclass(frozen=True)
class HField:
    """A terrain sampled for MuJoCo's ``<hfield>``.

    Attributes:
        heights: (nrow, ncol) ground heights (length units); row r is at
            ``y = centre_y − half_y + r·spacing`` and column c at ``x = centre_x − half_x + c·spacing``
            (MuJoCo's order: rows along +y, columns along +x).
        centre: (x, y) of the grid's centre.
        spacing: grid step (length units).
    """

    heights: np.ndarray
    centre: tuple[float, float]
    spacing: float

    @property
    def half(self) -> tuple[float, float]:
        nrow, ncol = self.heights.shape
        return (ncol - 1) * self.spacing / 2, (nrow - 1) * self.spacing / 2

    @property
    def base(self) -> float:
        return float(self.heights.min())

    @property
    def relief(self) -> float:
        """Height range of the samples (MuJoCo's elevation scale); at least 1e-6."""
        return max(float(self.heights.max() - self.heights.min()), 1e-6)

    def normalised(self) -> np.ndarray:
        """Samples scaled to [0, 1], as MuJoCo stores them (``model.hfield_data``)."""
        return ((self.heights - self.base) / self.relief).astype(np.float32)


def terrain_hfield(terrain, centre=(0.0, 0.0), half_extent: float = 30.0, spacing: float = 0.05) -> HField:
    """Sample ``terrain.height`` on a square grid of side ``2·half_extent`` about ``centre``."""
    if not (math.isfinite(spacing) and spacing > 0 and math.isfinite(half_extent) and half_extent > spacing):
        raise ValueError(f"need 0 < spacing < half_extent, got spacing {spacing!r}, half_extent {half_extent!r}")
    n = int(math.ceil(2 * half_extent / spacing)) + 1
    xs = centre[0] - half_extent + spacing * np.arange(n)
    ys = centre[1] - half_extent + spacing * np.arange(n)
    X, Y = np.meshgrid(xs, ys)  # (rows = y, cols = x)
    heights = np.asarray(terrain.height(X, Y), np.float64)
    return HField(heights=heights, centre=(float(centre[0]), float(centre[1])), spacing=float(spacing))


def load_hfield(model, hfield: HField) -> None:
    """Write ``hfield``'s samples into a compiled MuJoCo model built with it."""
    model.hfield_data[:] = hfield.normalised().ravel()


def worm_mjcf(
    spec: WormSpec,
    dt: float,
    gravity: float = 9.81,
    ground: bool = False,
    integrator: str = "RK4",
    friction: float = 1.0,
    slope: float = 0.0,
    hfield: HField | None = None,
    joint_ranges: bool = False,
    self_collision: bool = True,
    solref: tuple[float, float] | None = None,
) -> str:
    """MJCF text of ``spec``.

    Args:
        dt: MuJoCo ``timestep`` (s).
        gravity: magnitude along −z.
        ground: add the ground with contacts (else contacts are disabled: free flight).
        integrator: MuJoCo integrator name (``"RK4"``, ``"Euler"``, ``"implicitfast"``).
        friction: sliding friction of every geom (MuJoCo takes the larger of two geoms').
        slope: the ground plane rises ``slope`` per unit +x (a plane through the origin).
        hfield: ground relief instead of a plane (:func:`terrain_hfield`); load its samples
            into the compiled model with :func:`load_hfield`.
        joint_ranges: limit every hinge to ±``spec.joint_limit`` with MuJoCo's constraint.
        self_collision: non-adjacent segments collide with each other.
        solref: ``(time constant s, damping ratio)`` of every contact; None: MuJoCo's default.
    """
    a, m, h, b = spec.side, spec.mass, spec.hinge_height, spec.joint_damping
    half = a / 2
    lim = spec.joint_limit
    rng = f'limited="true" range="{-lim!r} {lim!r}"' if joint_ranges else 'limited="false"'
    # Segments collide with the ground always, with each other only with self_collision
    # (a contact needs contype of one geom to share a bit with conaffinity of the other).
    seg_bits = 'contype="1" conaffinity="1"' if self_collision else 'contype="1" conaffinity="0"'
    opened, closed = [], []
    for i in range(spec.n_segments):
        if i == 0:
            z0 = half + 1e-3 if ground else 0.0
            opened.append(f'<body name="seg0" pos="0 0 {z0!r}"><freejoint name="root"/>')
        else:
            u = spec.joint_axes[i - 1]
            opened.append(
                f'<body name="seg{i}" pos="{a!r} 0 0">'
                f'<joint name="j{i - 1}" type="hinge" pos="{-half!r} 0 {h!r}" '
                f'axis="{u[0]!r} {u[1]!r} {u[2]!r}" damping="{b!r}" {rng}/>'
            )
        opened.append(
            f'<geom name="g{i}" type="box" size="{half!r} {half!r} {half!r}" mass="{m!r}" {seg_bits} '
            f'friction="{friction!r} 0.005 0.0001"/>'
        )
        closed.append("</body>")
    motors = "".join(f'<motor joint="j{j}" gear="1"/>' for j in range(spec.n_joints))
    flag = "" if ground else '<flag contact="disable"/>'
    asset, floor = "", ""
    ground_bits = f'contype="0" conaffinity="1" friction="{friction!r} 0.005 0.0001"'
    if ground and hfield is not None:
        nrow, ncol = hfield.heights.shape
        hx, hy = hfield.half
        asset = (f'<asset><hfield name="terrain" nrow="{nrow}" ncol="{ncol}" '
                 f'size="{hx!r} {hy!r} {hfield.relief!r} 1.0"/></asset>')
        cx, cy = hfield.centre
        floor = f'<geom name="ground" type="hfield" hfield="terrain" pos="{cx!r} {cy!r} {hfield.base!r}" {ground_bits}/>'
    elif ground:
        # The plane z = slope·x: its normal (−s, 0, 1)/√(1+s²) is +z turned about +y by −atan(s).
        phi = -math.atan(slope)
        quat = f"{math.cos(phi / 2)!r} 0 {math.sin(phi / 2)!r} 0"
        floor = f'<geom name="ground" type="plane" size="0 0 1" quat="{quat}" {ground_bits}/>'
    default = f'<default><geom solref="{solref[0]!r} {solref[1]!r}"/></default>' if solref is not None else ""
    # Adjacent segments touch at their shared face: exclude those pairs, as snakejax does.
    excludes = "".join(f'<exclude body1="seg{i}" body2="seg{i + 1}"/>' for i in range(spec.n_segments - 1))
    return (
        "<mujoco>"
        '<compiler angle="radian"/>'
        f'<option timestep="{dt!r}" integrator="{integrator}" gravity="0 0 {-gravity!r}">{flag}</option>'
        f"{default}{asset}"
        f"<worldbody>{floor}{''.join(opened)}{''.join(closed)}</worldbody>"
        f"<contact>{excludes}</contact>"
        f"<actuator>{motors}</actuator>"
        "</mujoco>"
    )
