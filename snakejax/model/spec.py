"""Static description of a worm: counts, geometry, joint axes and muscle grouping.

A :class:`WormSpec` holds everything that fixes array *shapes* (number of segments, joints,
muscles, contact points).  It is hashable and is never traced.  Everything that may be
vmapped over (masses, damping, limits, contact constants, terrain slope, gravity) lives in
the traced :class:`snakejax.model.system.System` built from it.

Conventions (units: the cube side is the length unit, segment mass is the mass unit,
time in seconds, so forces are mass·length/s² and torques mass·length²/s²):

* Segments are numbered 0..n-1 along +x, the direction of travel.  Segment 0 is the
  floating base.  In the straight pose, segment i's centre is at x = i·side.
* Joint j joins segment j (parent) and j+1 (child) at their shared face, at height
  ``hinge_height`` above the face centre (default 0: the face centre).  The joint axis is
  given in the parent frame; the default, +y, is horizontal and perpendicular to the body,
  so the worm bends in the vertical x-z plane.  Positive angle pitches the child nose-down
  (right-hand rule about +y).
* Muscle k drives the joints in column k of ``muscle_map`` (shape joints × muscles); the
  default groups three adjacent joints per muscle, each receiving the muscle's full torque.
* Joint patterns (``joints``): ``"pitch"`` (every hinge about +y, the original),
  ``"pitch-yaw"`` (alternating +y, +z from joint 0, as in modular snake robots: the +z
  hinges turn the body in the ground plane, positive = the child turns left), or
  ``"yaw-at:J,K,…"`` (pitch hinges, but yaw hinges at the listed joints: a few joints that
  turn, the rest free to bend the body in the vertical plane).  A pattern
  builds the axes and, by default, the muscle map: the first ``n_muscles − n_yaw_muscles``
  muscles take contiguous groups of the pitch joints, the last ``n_yaw_muscles`` of the yaw
  joints.  With a pattern no muscle may drive both kinds of joint.  :meth:`WormSpec.pitch_yaw`
  builds the usual pitch-yaw worm (3 pitch muscles, 2 yaw muscles).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


def _default_muscle_map(n_joints: int, n_muscles: int) -> tuple[tuple[float, ...], ...]:
    """Contiguous groups of joints, as even as possible, one muscle each."""
    bounds = np.linspace(0, n_joints, n_muscles + 1).round().astype(int)
    rows = []
    for j in range(n_joints):
        k = int(np.searchsorted(bounds, j, side="right") - 1)
        rows.append(tuple(1.0 if kk == k else 0.0 for kk in range(n_muscles)))
    return tuple(rows)


JOINT_PATTERNS = ("pitch", "pitch-yaw", "yaw-at:J,K,...")
"""Joint-axis patterns of :attr:`WormSpec.joints` (the last with the yaw joints listed, e.g.
``"yaw-at:1,7"``)."""

STOP_LAWS = ("one-sided", "symmetric")
"""Joint-stop laws of :attr:`WormSpec.stop_law`."""

PITCH_AXIS, YAW_AXIS = (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)

BODIES = {
    "solid": dict(self_collision=True, stop_law="one-sided", limit_stiffness=1.0e5, limit_damping=300.0),
    "permeable": dict(self_collision=False, stop_law="symmetric", limit_stiffness=2000.0, limit_damping=20.0),
}
"""Named bodies, the :class:`WormSpec` fields each sets (:meth:`WormSpec.with_body`).

``"solid"``: non-adjacent segments collide and the stops hold (one-sided, stiffness 1e5,
damping 300).  ``"permeable"``: segments pass through each other and the stop is the soft
symmetric spring-damper (stiffness 2000, damping 20), the model of the first shipped gaits.
"""


def yaw_joints_of(pattern: str, n_joints: int) -> tuple[int, ...]:
    """The yaw joints of a joint pattern (``ValueError`` naming the problem for a bad one)."""
    if pattern == "pitch":
        return ()
    if pattern == "pitch-yaw":
        return tuple(range(1, n_joints, 2))
    if isinstance(pattern, str) and pattern.startswith("yaw-at:"):
        try:
            yaw = tuple(int(x) for x in pattern[len("yaw-at:"):].split(","))
        except ValueError:
            raise ValueError(f"{pattern!r}: 'yaw-at:' must list joint indices, e.g. 'yaw-at:1,7'") from None
        if any(not 0 <= j < n_joints for j in yaw) or len(set(yaw)) != len(yaw) or list(yaw) != sorted(yaw):
            raise ValueError(f"{pattern!r}: the yaw joints must be distinct, increasing, in [0, {n_joints})")
        if len(yaw) == n_joints:
            raise ValueError(f"{pattern!r}: leaves no pitch joint")
        return yaw
    raise ValueError(f"{pattern!r}: not a joint pattern ('pitch', 'pitch-yaw' or 'yaw-at:J,K,...')")


def _pattern_axes(pattern: str, n_joints: int) -> list[tuple[float, float, float]]:
    yaw = yaw_joints_of(pattern, n_joints)
    return [YAW_AXIS if j in yaw else PITCH_AXIS for j in range(n_joints)]


def _grouped_muscle_map(kinds: list[str], n_pitch: int, n_yaw: int) -> tuple[tuple[float, ...], ...]:
    """Contiguous groups of the pitch joints for the first muscles, of the yaw joints for the last."""
    nm = n_pitch + n_yaw
    rows = [[0.0] * nm for _ in kinds]
    for kind, first, count in (("pitch", 0, n_pitch), ("yaw", n_pitch, n_yaw)):
        idx = [j for j, k in enumerate(kinds) if k == kind]
        if count == 0:
            continue
        for pos, row in enumerate(_default_muscle_map(len(idx), count)):
            rows[idx[pos]][first + row.index(1.0)] = 1.0
    return tuple(tuple(r) for r in rows)


@dataclasses.dataclass(frozen=True)
class WormSpec:
    """The worm's static model (the original's defaults).

    Attributes:
        n_segments: number of cubic segments (original: 10).
        side: cube side length (original: 1.0, the length unit).
        mass: mass of each segment (original: 1.0).
        n_muscles: number of muscles (original: 3).
        joint_axes: per-joint hinge axis in the parent frame, shape (n_joints, 3); ``None``
            gives +y for every joint.  Normalised on construction.
        muscle_map: (n_joints, n_muscles) gain from muscle torque to joint torque; ``None``
            gives contiguous groups (joints 3k, 3k+1, 3k+2 for muscle k by default).
        hinge_height: height of the hinge line above the face centre, in [-side/2, side/2].
        joint_limit: symmetric joint limit (rad), default pi/2 (±90°), enforced by a stiff
            damped stop (``stop_law``).
        joint_damping: viscous joint damping (torque·s/rad).
        limit_stiffness: stop stiffness beyond the limit (torque/rad).
        limit_damping: stop damping while beyond the limit (torque·s/rad).
        contact_grid: contact points per cube edge: 2 samples the 8 corners, g > 2 samples
            every surface point of a g×g×g lattice (26 points for g = 3, 56 for g = 4).
        relief_contact: faces and edges feel the terrain's relief: every bump peak under a
            segment is a contact probe (:mod:`snakejax.physics.relief`); on a plane it adds
            nothing.  ``False``: the corners (``contact_grid``) alone touch the ground.
        joints: a joint pattern of :data:`JOINT_PATTERNS` (then ``joint_axes`` must be
            ``None`` or equal to the pattern's), or ``None``: the axes are ``joint_axes``
            (default: all pitch).
        n_yaw_muscles: with a pattern that has yaw joints, how many of the ``n_muscles``
            muscles drive them (the last ones); 0 otherwise.
        self_collision: non-adjacent segments collide as solid boxes
            (:mod:`snakejax.physics.collision`); ``False`` (default) lets them pass through
            each other.
        stop_law: the joint stop beyond the limits, torque ``τ = −k (q − q_hi) − c q̇`` above
            the upper limit (alike below).  ``"symmetric"`` (default) applies the
            spring-damper as written, which also pulls a joint leaving the stop;
            ``"one-sided"`` never pulls (``τ = −max(0, k (q − q_hi) + c q̇)``).

    :meth:`solid` is the solid worm: self-collision and stops that hold.
    """

    n_segments: int = 10
    side: float = 1.0
    mass: float = 1.0
    n_muscles: int = 3
    joint_axes: tuple[tuple[float, float, float], ...] | None = None
    muscle_map: tuple[tuple[float, ...], ...] | None = None
    hinge_height: float = 0.0
    joint_limit: float = math.pi / 2
    joint_damping: float = 0.05
    limit_stiffness: float = 2000.0
    limit_damping: float = 20.0
    contact_grid: int = 2
    relief_contact: bool = True
    joints: str | None = None
    n_yaw_muscles: int = 0
    self_collision: bool = False
    stop_law: str = "symmetric"

    @classmethod
    def pitch_yaw(cls, pitch_muscles: int = 3, yaw_muscles: int = 2, **kw) -> "WormSpec":
        """A worm with alternating pitch and yaw hinges, ``pitch_muscles`` + ``yaw_muscles``."""
        return cls(joints="pitch-yaw", n_muscles=pitch_muscles + yaw_muscles, n_yaw_muscles=yaw_muscles, **kw)

    @classmethod
    def solid(cls, **kw) -> "WormSpec":
        """The solid worm: non-adjacent segments collide and the stops hold (one-sided, stiffness
        1e5, damping 300: the strongest muscle torque stays within a fraction of a degree of the
        stop; on one cube about its face hinge, inertia 5/12, that is a natural frequency of
        490 rad/s at a damping ratio of about 0.7).  The stop is explicit in the semi-implicit
        step: stable at dt ≤ 1 ms (the default is 0.5 ms); at 2 ms a strongly driven worm blows
        up, which the blow-up check reports.  Other fields as given."""
        return cls(**{**BODIES["solid"], **kw})

    def with_body(self, body: str) -> "WormSpec":
        """This worm with the fields of the named body of :data:`BODIES` (``"solid"`` or
        ``"permeable"``); every other field kept."""
        if body not in BODIES:
            raise ValueError(f"body must be one of {list(BODIES)}, got {body!r}")
        return dataclasses.replace(self, **BODIES[body])

    @property
    def body(self) -> str | None:
        """The name of the body of :data:`BODIES` whose fields this spec has, else ``None``."""
        for name, fields in BODIES.items():
            if all(getattr(self, k) == v for k, v in fields.items()):
                return name
        return None

    @classmethod
    def yaw_at(cls, yaw_joints, pitch_muscles: int = 3, yaw_muscles: int | None = None, **kw) -> "WormSpec":
        """Pitch hinges with yaw hinges at ``yaw_joints`` (``joints="yaw-at:…"``); by default one
        yaw muscle per yaw joint."""
        yaw = tuple(int(j) for j in yaw_joints)
        n_yaw = len(yaw) if yaw_muscles is None else yaw_muscles
        return cls(joints="yaw-at:" + ",".join(map(str, yaw)), n_muscles=pitch_muscles + n_yaw, n_yaw_muscles=n_yaw,
                   **kw)

    def __post_init__(self):
        if not isinstance(self.n_segments, (int, np.integer)) or self.n_segments < 2:
            raise ValueError(f"WormSpec.n_segments must be an integer >= 2, got {self.n_segments!r}")
        for name in ("side", "mass"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"WormSpec.{name} must be a positive finite number, got {v!r}")
        nj = self.n_segments - 1
        if not isinstance(self.n_muscles, (int, np.integer)) or not 1 <= self.n_muscles <= nj:
            raise ValueError(f"WormSpec.n_muscles must be an integer in [1, {nj}], got {self.n_muscles!r}")
        if self.joints is not None:
            try:
                yaw_joints_of(self.joints, nj)
            except ValueError as e:
                raise ValueError(f"WormSpec.joints {e}") from None
        if not isinstance(self.n_yaw_muscles, (int, np.integer)) or self.n_yaw_muscles < 0:
            raise ValueError(f"WormSpec.n_yaw_muscles must be an integer >= 0, got {self.n_yaw_muscles!r}")
        kinds = None
        if self.joints is not None:
            pattern_axes = tuple(_pattern_axes(self.joints, nj))
            if self.joint_axes is not None and not np.allclose(np.asarray(self.joint_axes, float), pattern_axes):
                raise ValueError(f"WormSpec: joint_axes disagree with joints={self.joints!r}; give one or the other")
            kinds = ["pitch" if a == PITCH_AXIS else "yaw" for a in _pattern_axes(self.joints, nj)]
            n_kind = {k: kinds.count(k) for k in ("pitch", "yaw")}
            n_pitch_m = self.n_muscles - self.n_yaw_muscles
            if self.joints == "pitch" and self.n_yaw_muscles:
                raise ValueError("WormSpec: a pitch-only worm has no yaw joints for n_yaw_muscles to drive")
            if self.joints != "pitch" and not 1 <= self.n_yaw_muscles <= n_kind["yaw"]:
                raise ValueError(
                    f"WormSpec: joints={self.joints!r} has {n_kind['yaw']} yaw joints; n_yaw_muscles must be in "
                    f"[1, {n_kind['yaw']}], got {self.n_yaw_muscles}"
                )
            if not 1 <= n_pitch_m <= n_kind["pitch"]:
                raise ValueError(
                    f"WormSpec: {self.n_muscles} muscles - {self.n_yaw_muscles} yaw muscles leaves {n_pitch_m} pitch "
                    f"muscles for {n_kind['pitch']} pitch joints"
                )
            object.__setattr__(self, "joint_axes", pattern_axes)
            if self.muscle_map is None:
                object.__setattr__(self, "muscle_map", _grouped_muscle_map(kinds, n_pitch_m, self.n_yaw_muscles))
        elif self.n_yaw_muscles:
            raise ValueError("WormSpec.n_yaw_muscles needs a joint pattern (joints='pitch-yaw')")
        if self.joint_axes is None:
            axes = np.tile([0.0, 1.0, 0.0], (nj, 1))
        else:
            axes = np.asarray(self.joint_axes, dtype=float)
            if axes.shape != (nj, 3):
                raise ValueError(f"WormSpec.joint_axes must have shape ({nj}, 3), got {axes.shape}")
            norms = np.linalg.norm(axes, axis=1)
            if not np.all(np.isfinite(axes)) or np.any(norms < 1e-9):
                raise ValueError("WormSpec.joint_axes must be finite and non-zero")
            axes = axes / norms[:, None]
        object.__setattr__(self, "joint_axes", tuple(tuple(float(c) for c in a) for a in axes))
        if self.muscle_map is None:
            mm = _default_muscle_map(nj, self.n_muscles)
        else:
            arr = np.asarray(self.muscle_map, dtype=float)
            if arr.shape != (nj, self.n_muscles):
                raise ValueError(
                    f"WormSpec.muscle_map must have shape (n_joints, n_muscles) = ({nj}, {self.n_muscles}), "
                    f"got {arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise ValueError("WormSpec.muscle_map must be finite")
            mm = tuple(tuple(float(c) for c in row) for row in arr)
        object.__setattr__(self, "muscle_map", mm)
        if kinds is not None:
            arr = np.asarray(mm)
            for k in range(self.n_muscles):
                driven = {kinds[j] for j in np.flatnonzero(arr[:, k])}
                if len(driven) > 1:
                    raise ValueError(
                        f"WormSpec: muscle {k} drives both pitch and yaw joints; with joints={self.joints!r} each "
                        "muscle must drive one kind (the muscle map does not match the joint pattern)"
                    )
                want = "yaw" if k >= self.n_muscles - self.n_yaw_muscles else "pitch"
                if driven and driven != {want}:
                    raise ValueError(
                        f"WormSpec: muscle {k} drives {driven.pop()} joints but is a {want} muscle (the last "
                        f"n_yaw_muscles={self.n_yaw_muscles} muscles drive the yaw joints)"
                    )
        if not abs(self.hinge_height) <= self.side / 2:
            raise ValueError(f"WormSpec.hinge_height must lie in [-side/2, side/2], got {self.hinge_height!r}")
        if not 0 < self.joint_limit <= math.pi:
            raise ValueError(f"WormSpec.joint_limit must be in (0, pi], got {self.joint_limit!r}")
        for name in ("joint_damping", "limit_stiffness", "limit_damping"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"WormSpec.{name} must be finite and >= 0, got {v!r}")
        if not isinstance(self.self_collision, (bool, np.bool_)):
            raise ValueError(f"WormSpec.self_collision must be True or False, got {self.self_collision!r}")
        if self.stop_law not in STOP_LAWS:
            raise ValueError(f"WormSpec.stop_law must be one of {STOP_LAWS}, got {self.stop_law!r}")
        if not isinstance(self.relief_contact, (bool, np.bool_)):
            raise ValueError(f"WormSpec.relief_contact must be True or False, got {self.relief_contact!r}")
        if not isinstance(self.contact_grid, (int, np.integer)) or self.contact_grid < 2:
            raise ValueError(f"WormSpec.contact_grid must be an integer >= 2, got {self.contact_grid!r}")

    @property
    def n_joints(self) -> int:
        return self.n_segments - 1

    @property
    def n_dof(self) -> int:
        """Generalized velocity dimension: 6 for the floating base plus one per hinge."""
        return 6 + self.n_joints

    @property
    def length(self) -> float:
        """Body length of the straight worm (length units)."""
        return self.n_segments * self.side

    def contact_points(self) -> np.ndarray:
        """Contact sample points on one cube, in its body frame, shape (P, 3)."""
        g = self.contact_grid
        s = np.linspace(-0.5, 0.5, g) * self.side
        pts = np.stack(np.meshgrid(s, s, s, indexing="ij"), axis=-1).reshape(-1, 3)
        on_surface = np.any(np.isclose(np.abs(pts), self.side / 2), axis=1)
        return pts[on_surface]

    @property
    def yaw_muscles(self) -> tuple[int, ...]:
        """Indices of the muscles that drive yaw joints (the steering muscles); () if none."""
        return tuple(range(self.n_muscles - self.n_yaw_muscles, self.n_muscles))

    def muscle_matrix(self) -> np.ndarray:
        """(n_joints, n_muscles) muscle-to-joint torque map."""
        return np.asarray(self.muscle_map, dtype=float)
