"""The interactive 3D view of a scored rollout: one self-contained HTML page (``snakejax view``).

:func:`write_view` runs a controller on its own task (terrain, slope, heading and gait timing
from the controller file's ``task`` record, or a run folder's ``config.json``) through
:func:`snakejax.engine.evaluate.evaluate_trajectory`, the evaluation's own step loop, so the
page shows the motion that was scored and its score equals ``snakejax evaluate``'s under the
same settings.  :func:`show` returns the same page for Jupyter (an ``<iframe srcdoc>``).

The page needs no network and no server: three.js r187 with its OrbitControls (vendored in
``static/``, MIT licence beside it) and the page's own script and style are inlined into it
when it is written.  The rollout rides in one JSON block (``<script id="snakejax-data">``):
per worm, each segment's position (F, nb, 3) and quaternion (F, nb, 4, as x, y, z, w) at every
frame, the centre of mass (F, 3), the march/pause phase and cycle (F,), and, for the main
worms, the touching contact points with their normal forces (:mod:`snakejax.viz.contacts`):
rows (x, y, z, f_x, f_y, f_z, kind) with ``f = f_n n`` (kind 0 ground, 1 segment–segment),
frame k's rows from ``contact_start[k]`` to ``contact_start[k + 1]``.  Arrays are little-endian
float32 (int32, uint8 where named) in base64; frames are ``round(0.04 / dt)`` steps apart
(25 per second), so a 15-s rollout with 8 copies takes about 1.3 MB besides three.js's 0.77 MB.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import pathlib
import re
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..control.files import SavedController
from ..engine.evaluate import as_records, evaluate_trajectory
from ..model.terrain import Plane, Terrain
from ..physics.kinematics import forward_kinematics
from ..physics.quantities import center_of_mass
from ..task.objective import ObjectiveConfig, horizon_steps
from ..task.phases import gait_phases
from .contacts import contact_forces
from .scene import Scene, evaluate_command, load_source, scene_for

STATIC = pathlib.Path(__file__).parent / "static"
FRAME_DT = 0.04
"""Seconds between the page's frames (25 per second), rounded to whole steps."""
NUDGE_SCALE = 1e-4
"""Std of the ghost copies' nudges, as a fraction of each parameter's bound range (training's
``replica_noise``)."""
MAX_SECONDS = 120.0
"""Longest rollout a page shows (s): the rollout is recorded at every step before thinning."""
MAX_GRID = 250_000
"""Most height samples of a drawn non-planar ground."""
COLORS = {"main": "#2f6fdf", "copy": "#2f6fdf", "compare": "#e8751a"}


class Rollout(NamedTuple):
    """One worm's recorded motion at the page's frame rate (numpy).

    Attributes: ``system``; ``outcome`` (:func:`~snakejax.engine.evaluate.as_records` dict, the
    score); ``frames`` (a :class:`~snakejax.model.state.State` of batch (F,)); ``phase`` (F,)
    uint8, 1 marching, 0 pausing, 2 holding the pause after the scored window; ``cycle`` (F,)
    int, the current cycle (1-based; 0 before the first march)."""

    system: object
    outcome: dict
    frames: object
    phase: np.ndarray
    cycle: np.ndarray


def frame_stride(dt: float) -> int:
    """Steps between the page's frames: ``round(FRAME_DT / dt)``, at least 1."""
    return max(1, int(round(FRAME_DT / dt)))


def view_steps(scene: Scene, seconds: float | None) -> int:
    """Steps simulated: the objective's whole horizon (or ``seconds``), rounded up to whole frames."""
    k = frame_stride(scene.dt)
    if seconds is None:
        n = horizon_steps(scene.objective, scene.dt)
    else:
        seconds = float(seconds)
        if not (math.isfinite(seconds) and 0 < seconds <= MAX_SECONDS):
            raise ValueError(f"seconds must be in (0, {MAX_SECONDS:g}] s, got {seconds!r}")
        n = max(1, math.ceil(seconds / scene.dt - 1e-9))
    return -(-n // k) * k


def rollout(saved: SavedController, scene: Scene, n_steps: int, params=None, engine: str = "auto") -> Rollout:
    """Run ``params`` (default the controller's) on ``scene`` for ``n_steps`` steps (a multiple
    of :func:`frame_stride`), recording every step (for the exact march/pause phases) and
    keeping every stride-th state."""
    theta = saved.params if params is None else params
    system, outcome, every = evaluate_trajectory(
        theta, frame_dt=scene.dt, spec=saved.spec, layout=saved.layout, terrain=scene.terrain, dt=scene.dt,
        config=scene.objective, contact=scene.contact, dtype=scene.dtype, n_steps=int(n_steps), engine=engine)
    phases = gait_phases(scene.objective, every)
    k = frame_stride(scene.dt)
    frames = jax.tree_util.tree_map(lambda x: np.asarray(x[..., ::k]), every)
    n = len(phases.marching)
    steps = np.minimum(np.arange(len(frames.time)) * k, n - 1)
    marching = np.asarray(phases.marching)
    starts = np.cumsum(np.diff(np.concatenate([[False], marching]).astype(np.int8)) == 1)
    phase = marching[steps].astype(np.uint8)
    if math.isfinite(phases.window_end):
        phase[np.asarray(frames.time) >= np.float32(phases.window_end)] = 2
    return Rollout(system, as_records(outcome)[0], frames, phase, starts[steps].astype(np.int32))


def nudged(saved: SavedController, copies: int, seed: int = 0) -> np.ndarray:
    """``copies − 1`` nudged copies of the controller, (copies − 1, P): Gaussian nudges of
    :data:`NUDGE_SCALE` of each bound range, clipped to the bounds."""
    lo, hi = saved.layout.bounds()
    theta = np.asarray(saved.params, float)
    z = np.random.default_rng(seed).standard_normal((copies - 1, theta.size))
    return np.clip(theta + NUDGE_SCALE * (hi - lo) * z, lo, hi)


def _b64(a, dtype="<f4") -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype).tobytes()).decode("ascii")


def _quaternions(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) as unit quaternions (..., 4), (x, y, z, w) with w ≥ 0.

    Shepperd's method: the largest of |w|, |x|, |y|, |z| comes from a diagonal sum and the other
    three from off-diagonal sums divided by it, so no component is the square root of a small
    difference (that would lose half the digits of a near-identity rotation)."""
    R = np.asarray(R, np.float64)
    m = lambda i, j: R[..., i, j]  # noqa: E731
    tr = m(0, 0) + m(1, 1) + m(2, 2)
    cands = []
    # one candidate quaternion per choice of pivot, each scaled by 4 × its pivot component
    cands.append(np.stack([m(2, 1) - m(1, 2), m(0, 2) - m(2, 0), m(1, 0) - m(0, 1), 1 + tr], -1))
    cands.append(np.stack([1 + m(0, 0) - m(1, 1) - m(2, 2), m(0, 1) + m(1, 0), m(0, 2) + m(2, 0),
                           m(2, 1) - m(1, 2)], -1))
    cands.append(np.stack([m(0, 1) + m(1, 0), 1 - m(0, 0) + m(1, 1) - m(2, 2), m(1, 2) + m(2, 1),
                           m(0, 2) - m(2, 0)], -1))
    cands.append(np.stack([m(0, 2) + m(2, 0), m(1, 2) + m(2, 1), 1 - m(0, 0) - m(1, 1) + m(2, 2),
                           m(1, 0) - m(0, 1)], -1))
    pivot = np.argmax(np.stack([tr, m(0, 0), m(1, 1), m(2, 2)], -1), -1)
    q = np.take_along_axis(np.stack(cands, -2), pivot[..., None, None], -2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:] < 0, -q, q)


CHUNK = 64
"""Frames per compiled call of :func:`frame_quantities` (the last chunk is padded)."""
_COMPILED: dict = {}


def _frame_quantities(system, frames):
    kin = forward_kinematics(system, frames)
    pos = jnp.stack(kin.pst)  # (3, nb, C)
    R = jnp.stack([jnp.stack(kin.Rst[a]) for a in range(3)])  # (3, 3, nb, C)
    return pos, R, center_of_mass(system, frames), contact_forces(system, frames)


def _compiled(system):
    """:func:`_frame_quantities` compiled with ``system`` folded in (cached by its values)."""
    leaves, tree = jax.tree_util.tree_flatten(system)
    key = (tree, tuple((a.dtype.str, a.shape, a.tobytes()) for a in map(np.asarray, leaves)))
    if key not in _COMPILED:
        if len(_COMPILED) >= 8:
            _COMPILED.clear()
        _COMPILED[key] = jax.jit(lambda frames: _frame_quantities(system, frames))
    return _COMPILED[key]


def frame_quantities(system, frames):
    """Of every frame (``frames`` a :class:`~snakejax.model.state.State` of batch (F,)): each
    segment's world position (F, nb, 3) and quaternion (F, nb, 4: x, y, z, w), the centre of
    mass (F, 3) and the :class:`~snakejax.viz.contacts.Contacts` (numpy, time last)."""
    fn = _compiled(system)
    T = int(np.shape(frames.time)[0])
    pad = (-T) % CHUNK
    padded = jax.tree_util.tree_map(lambda x: np.concatenate([x, np.repeat(x[..., -1:], pad, -1)], -1), frames)
    parts = [fn(jax.tree_util.tree_map(lambda x, i=i: x[..., i:i + CHUNK], padded)) for i in range(0, T + pad, CHUNK)]
    pos, R, com, c = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, -1)[..., :T], *parts)
    pos = np.moveaxis(np.asarray(pos, np.float64), 0, -1)  # (nb, F, 3)
    R = np.moveaxis(np.asarray(R, np.float64), (0, 1), (-2, -1))  # (nb, F, 3, 3)
    return np.swapaxes(pos, 0, 1), np.swapaxes(_quaternions(R), 0, 1), np.asarray(com, np.float64).T, c


def _filled(a: np.ndarray) -> np.ndarray:
    """``a`` (F, ...) with every frame holding a non-finite number replaced by the last finite one
    (a rollout that blew up freezes on its last drawable pose)."""
    a = np.array(a)
    ok = np.isfinite(a.reshape(len(a), -1)).all(-1)
    last = 0
    for i in range(len(a)):
        if ok[i]:
            last = i
        else:
            a[i] = a[last]
    return a


def _contact_rows(c) -> tuple[np.ndarray, np.ndarray]:
    """The touching contacts of every frame (:class:`~snakejax.viz.contacts.Contacts`) as rows
    (M, 7) and each frame's first row (F + 1,)."""
    rows, start = [], [0]
    for k in range(c.ground_force.shape[-1]):
        g, p = c.ground_touching[..., k], c.pair_touching[..., k]
        gf, pf = c.ground_force[g, k], c.pair_force[p, k]
        rows.append(np.concatenate([
            np.column_stack([c.ground_pos[:, g, k].T, c.ground_normal[:, g, k].T * gf[:, None], np.zeros(len(gf))]),
            np.column_stack([c.pair_pos[:, p, k].T, c.pair_normal[:, p, k].T * pf[:, None], np.ones(len(pf))])]))
        start.append(start[-1] + len(rows[-1]))
    return np.nan_to_num(np.concatenate(rows)), np.asarray(start, np.int32)


def _worm(name: str, role: str, r: Rollout, offset, contacts: bool) -> dict:
    pos, quat, com, c = frame_quantities(r.system, r.frames)
    com = _filled(com)
    w = {"name": name, "role": role, "color": COLORS[role], "offset": [float(x) for x in offset],
         "segments": int(pos.shape[1]), "outcome": r.outcome,
         "pos": _b64(_filled(pos)), "quat": _b64(_filled(quat)), "com": _b64(com),
         "phase": _b64(r.phase, "u1"), "cycle": _b64(r.cycle, "<i4"),
         "final_com": [float(x) for x in com[-1]]}
    if contacts:
        rows, start = _contact_rows(c)
        w.update(contacts=_b64(rows), contact_start=_b64(start, "<i4"))
    return w


def _ground(terrain: Terrain, system, lo, hi) -> dict:
    """The ground under the box ``lo``..``hi`` (x, y) as a height grid: a plane by its corners
    (drawn exactly), other terrains at spacing ≤ 0.1 (at most :data:`MAX_GRID` samples)."""
    if isinstance(terrain, Plane):
        nx = ny = 2
    else:
        h = max(0.1, math.sqrt((hi[0] - lo[0]) * (hi[1] - lo[1]) / MAX_GRID))
        nx, ny = (int(math.ceil((hi[i] - lo[i]) / h)) + 1 for i in range(2))
    xs, ys = np.linspace(lo[0], hi[0], nx), np.linspace(lo[1], hi[1], ny)
    X, Y = np.meshgrid(xs, ys)  # (ny, nx)
    f = system.dtype
    Z = np.asarray(jnp.broadcast_to(system.terrain.height(jnp.asarray(X, f), jnp.asarray(Y, f)), X.shape))
    return {"kind": "plane" if isinstance(terrain, Plane) else "field", "nx": nx, "ny": ny,
            "x0": float(lo[0]), "y0": float(lo[1]), "x1": float(hi[0]), "y1": float(hi[1]), "z": _b64(Z)}


def view_data(source, *, compare=None, copies: int = 1, seconds: float | None = None, terrain: Terrain | None = None,
              heading_deg: float | None = None, objective: ObjectiveConfig | None = None, engine: str = "auto") -> dict:
    """The page's data (module doc) for ``source`` with ``copies − 1`` nudged ghosts and an
    optional ``compare`` controller beside it on the same scene (:func:`write_view`)."""
    if isinstance(copies, bool) or not isinstance(copies, (int, np.integer)) or copies < 1:
        raise ValueError(f"copies must be a positive integer, got {copies!r}")
    src = load_source(source)
    other = None if compare is None else load_source(compare)
    scene = scene_for(src, terrain, heading_deg, objective)
    n_steps = view_steps(scene, seconds)
    name = src.saved.name or "controller"
    main = rollout(src.saved, scene, n_steps, engine=engine)
    worms = [("main", name, main)]
    for i, theta in enumerate(nudged(src.saved, copies)):
        worms.append(("copy", f"{name} nudged copy {i + 1}", rollout(src.saved, scene, n_steps, theta, engine)))
    if other is not None:
        worms.append(("compare", other.saved.name or "compare", rollout(other.saved, scene, n_steps, engine=engine)))
    side = float(src.saved.spec.side)
    ys = {role: [] for role in COLORS}
    for role, _, r in worms:
        ys[role].append(np.asarray(r.frames.pos)[1])
    offset_y = 0.0
    if other is not None and isinstance(scene.terrain, Plane):  # a plane is the same beside the worm: show it there
        offset_y = float(np.nanmax(np.concatenate(ys["main"] + ys["copy"])) - np.nanmin(np.concatenate(ys["compare"])))
        offset_y += 3.0 * side
    pts = []
    out = []
    for role, label, r in worms:
        offset = (0.0, offset_y if role == "compare" else 0.0, 0.0)
        w = _worm(label, role, r, offset, contacts=role != "copy")
        out.append(w)
        p = np.frombuffer(base64.b64decode(w["pos"]), "<f4").reshape(-1, 3)
        pts.append(p[np.isfinite(p).all(-1)] + np.asarray(offset, np.float32))
    allp = np.concatenate(pts)
    length = float(src.saved.spec.length)
    margin = (2.0 if isinstance(scene.terrain, Plane) else 0.35) * length
    lo = np.nanmin(allp[:, :2], 0) - margin
    hi = np.nanmax(allp[:, :2], 0) + margin
    system = main.system
    mass = float(np.asarray(system.mass)[0]) * float(np.linalg.norm(np.asarray(system.gravity)))
    frame_time = np.asarray(main.frames.time, np.float64)
    return {
        "format": "snakejax.view", "version": 1, "title": f"{name} · snakejax", "scene": scene.label,
        "frame_count": int(len(frame_time)), "frame_dt": float(frame_stride(scene.dt) * scene.dt), "dt": scene.dt,
        "time": _b64(frame_time), "side": side, "length": length, "heading": scene.objective.heading,
        "n_cycles": scene.objective.n_cycles, "switching": scene.objective.gait.switching,
        "force_scale": side / mass, "weight": mass, "ground": _ground(scene.terrain, system, lo, hi),
        "self_collision": bool(src.saved.spec.self_collision), "worms": out,
        "evaluate": evaluate_command(src, scene),
    }


def _script(text: str) -> str:
    """``text`` safe inside a ``<script>`` element."""
    return re.sub(r"</(script)", r"<\\/\1", text, flags=re.IGNORECASE).replace("<!--", "<\\!--")


def page_html(data: dict) -> str:
    """The self-contained page of ``data`` (:func:`view_data`)."""
    parts = {
        "TITLE": html.escape(data["title"]),
        "CSS": (STATIC / "view.css").read_text(encoding="utf-8"),
        "DATA": json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/"),
        "THREE": _script((STATIC / "three.bundle.min.js").read_text(encoding="utf-8")),
        "APP": _script((STATIC / "view.js").read_text(encoding="utf-8")),
    }
    template = (STATIC / "view.html").read_text(encoding="utf-8")
    return re.sub(r"@@SNAKEJAX_([A-Z]+)@@", lambda m: parts[m.group(1)], template)


def write_view(source, out="view.html", **kwargs) -> pathlib.Path:
    """Write the interactive 3D page of ``source`` (a preset name, controller JSON file, run
    folder or :class:`SavedController`) to ``out``; returns its path.

    Keyword arguments (:func:`view_data`): ``compare`` (a second controller, drawn beside it:
    offset sideways on a plane, overlaid elsewhere), ``copies`` (K ≥ 1 worms: the controller
    and K − 1 nudged ghosts), ``seconds`` (default the task's whole horizon), ``terrain``,
    ``heading_deg``, ``objective`` (replacing the controller's task), ``engine``.
    """
    return save_page(page_html(view_data(source, **kwargs)), out)


def save_page(page: str, out) -> pathlib.Path:
    """Write ``page`` to ``out`` (its folder made if needed) atomically; returns the path."""
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    tmp.write_text(page, encoding="utf-8")
    os.replace(tmp, out)
    return out


class View:
    """A page of :func:`show`: rendered inline by Jupyter (``_repr_html_``, an ``<iframe
    srcdoc>``: offline), ``.html`` the page, ``.data`` its data, ``.save(path)``."""

    def __init__(self, page: str, data: dict, height: int = 560):
        self.html, self.data, self.height = page, data, int(height)

    def _repr_html_(self) -> str:
        return (f'<iframe srcdoc="{html.escape(self.html, quote=True)}" sandbox="allow-scripts" '
                f'style="width:100%;height:{self.height}px;border:0" title="{html.escape(self.data["title"])}"></iframe>')

    def save(self, path) -> pathlib.Path:
        return save_page(self.html, path)


def show(source, *, height: int = 560, **kwargs) -> View:
    """The page of :func:`write_view` for a notebook: ``show("lee2009", seconds=3)`` in a cell
    draws the worm inline (``height`` in pixels)."""
    data = view_data(source, **kwargs)
    return View(page_html(data), data, height)
