"""The worm as a MuJoCo MJCF model (for the independent reference test and the benchmark).

Nested bodies, segment i's frame at its centre of mass, a free joint on segment 0, one hinge
per joint at the spec's hinge point and axis, box geoms of the spec's mass (a solid cube of
side a has inertia m a²/6 about every centre axis, exactly snakejax's), the spec's joint
damping, no joint limits, one motor (gear 1) per hinge.  Needs no MuJoCo import itself.
"""

from __future__ import annotations

from .spec import WormSpec


def worm_mjcf(
    spec: WormSpec,
    dt: float,
    gravity: float = 9.81,
    ground: bool = False,
    integrator: str = "RK4",
    friction: float = 1.0,
) -> str:
    """MJCF text of ``spec``.

    Args:
        dt: MuJoCo ``timestep`` (s).
        gravity: magnitude along −z.
        ground: add a ground plane with contacts (else contacts are disabled: free flight).
        integrator: MuJoCo integrator name (``"RK4"``, ``"Euler"``, ``"implicitfast"``).
        friction: sliding friction of the geoms when ``ground`` is on.
    """
    a, m, h, b = spec.side, spec.mass, spec.hinge_height, spec.joint_damping
    half = a / 2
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
                f'axis="{u[0]!r} {u[1]!r} {u[2]!r}" damping="{b!r}" limited="false"/>'
            )
        opened.append(
            f'<geom type="box" size="{half!r} {half!r} {half!r}" mass="{m!r}" friction="{friction!r} 0.005 0.0001"/>'
        )
        closed.append("</body>")
    motors = "".join(f'<motor joint="j{j}" gear="1"/>' for j in range(spec.n_joints))
    flag = "" if ground else '<flag contact="disable"/>'
    plane = '<geom name="ground" type="plane" size="0 0 1"/>' if ground else ""
    # Adjacent segments touch at their shared face: exclude those pairs, as snakejax does.
    excludes = "".join(f'<exclude body1="seg{i}" body2="seg{i + 1}"/>' for i in range(spec.n_segments - 1))
    return (
        "<mujoco>"
        f'<option timestep="{dt!r}" integrator="{integrator}" gravity="0 0 {-gravity!r}">{flag}</option>'
        f"<worldbody>{plane}{''.join(opened)}{''.join(closed)}</worldbody>"
        f"<contact>{excludes}</contact>"
        f"<actuator>{motors}</actuator>"
        "</mujoco>"
    )
