"""The scene a gait is shown on: the controller to show, its own task and physics, and the
``snakejax evaluate`` command that scores it there.

:func:`load_source` reads a preset, a controller file or a run folder; :func:`scene_for` resolves
the ground (:class:`~snakejax.model.terrain.Terrain`), the objective (gait timing, heading), dt,
precision and contact law from the file's ``task`` and ``physics`` records and the run folder's
``config.json``, each replaceable; :func:`evaluate_command` is the command line that gives the
same score.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
from typing import NamedTuple

import numpy as np

from ..control.files import SavedController, load_controller, resolve_controller
from ..control.gait import GaitConfig
from ..model.system import ContactParams
from ..model.terrain import BUMP_DENSITY, BUMP_HEIGHT, BUMP_WIDTH, TERRAIN_KINDS, Bumps, Plane, Terrain, make_terrain
from ..physics.simulate import DEFAULT_DT
from ..task.objective import ObjectiveConfig


class Source(NamedTuple):
    """A controller to show: the controller, the run folder's ``config.json`` (or None) and
    where it came from (a path, or None for a preset or an object)."""

    saved: SavedController
    run: dict | None = None
    path: pathlib.Path | None = None


def load_source(source) -> Source:
    """A :class:`Source` from a preset name, a controller JSON file, a run folder (its
    ``best_controller.json`` and ``config.json``), a :class:`SavedController` or a Source."""
    if isinstance(source, Source):
        return source
    if isinstance(source, SavedController):
        return Source(source)
    path = pathlib.Path(os.fspath(source))
    if path.is_dir():
        best = path / "best_controller.json"
        if not best.is_file():
            raise FileNotFoundError(f"{path}: no best_controller.json (not a finished snakejax train run folder)")
        run = None
        if (path / "config.json").is_file():
            try:
                run = json.loads((path / "config.json").read_text())
            except json.JSONDecodeError as e:
                raise ValueError(f"{path / 'config.json'}: not valid JSON ({e})") from None
            if not isinstance(run, dict):
                raise ValueError(f"{path / 'config.json'}: not a JSON object")
        return Source(load_controller(best), run, path)
    saved = resolve_controller(str(source))
    return Source(saved, None, path if path.is_file() else None)


@dataclasses.dataclass(frozen=True)
class Scene:
    """What every worm of a page runs on: the ground, the objective (gait timing, heading),
    the step ``dt`` (s), its precision and the ground contact law; ``label`` describes it."""

    terrain: Terrain
    objective: ObjectiveConfig
    dt: float
    dtype: str
    contact: ContactParams
    label: str


def task_terrain(task: dict | None, **typed) -> Terrain:
    """The ground of a ``task`` record (:func:`snakejax.control.files.task_record`), with any
    of ``terrain``, ``slope``, ``bump_height``, ``bump_width``, ``bump_density``,
    ``terrain_seed`` given in ``typed`` replacing the record's (a slope alone on a plane turns
    it into a slope, or flat for 0)."""
    task = task or {}
    bumps = task.get("bumps") or {}
    kind = task.get("terrain", "flat")
    value = {"terrain": kind if kind in TERRAIN_KINDS else "flat", "slope": float(task.get("slope", 0.0)),
             "bump_height": bumps.get("height", BUMP_HEIGHT), "bump_width": bumps.get("width", BUMP_WIDTH),
             "bump_density": bumps.get("density", BUMP_DENSITY), "terrain_seed": bumps.get("first_seed", 0)}
    unknown = sorted(set(typed) - set(value))
    if unknown:
        raise ValueError(f"unknown ground settings {unknown}; known: {sorted(value)}")
    value.update({k: v for k, v in typed.items() if v is not None})
    if typed.get("terrain") is None and value["terrain"] in ("flat", "slope"):
        value["terrain"] = "slope" if value["slope"] != 0.0 else "flat"
    return make_terrain(value["terrain"], value["slope"], value["bump_height"], value["bump_width"],
                        value["bump_density"], value["terrain_seed"])


def scene_for(source, terrain: Terrain | None = None, heading_deg: float | None = None,
              objective: ObjectiveConfig | None = None) -> Scene:
    """The controller's own task and physics (its file's ``task`` and ``physics`` records, a run
    folder's ``config.json``; defaults where absent), ``terrain``, ``heading_deg`` (degrees
    from +x) and ``objective`` replacing them where given."""
    src = load_source(source)
    task, run, physics = src.saved.task or {}, src.run or {}, src.saved.physics or {}
    law = physics.get("contact") or {}
    terrain = task_terrain(task) if terrain is None else terrain
    if not isinstance(terrain, Terrain):
        raise ValueError(f"terrain must be a snakejax Terrain, got {type(terrain).__name__}")
    heading = float(task.get("heading_deg", 0.0) if heading_deg is None else heading_deg)
    if not math.isfinite(heading):
        raise ValueError(f"the heading must be finite (degrees), got {heading!r}")
    if objective is None:
        objective = ObjectiveConfig(
            gait=GaitConfig(march_time=float(task.get("march_time", 3.0)), max_pause=float(task.get("max_pause", 2.0))),
            n_cycles=int(task.get("n_cycles", 3)), heading=math.radians(heading),
            heading_penalty=float(run.get("heading_penalty", 0.0)))
    elif heading_deg is not None:
        objective = dataclasses.replace(objective, heading=math.radians(heading))
    dt = float(run.get("dt", physics.get("dt", DEFAULT_DT)))
    dtype = str(run.get("dtype", physics.get("dtype", "float32")))
    default = ContactParams()
    contact = ContactParams(stiffness=float(law.get("stiffness", default.stiffness)),
                            friction=float(run.get("friction", law.get("friction", default.friction))))
    return Scene(terrain, objective, dt, dtype, contact, _label(terrain, objective, dt, contact))


def ground_label(terrain: Terrain) -> str:
    """A short description of a ground: ``flat ground``, ``slope 0.1``, ``bumps H 0.05 W 0.5 ...``."""
    if isinstance(terrain, Plane):
        s = float(terrain.slope)
        return "flat ground" if s == 0.0 else f"slope {s:g}"
    if isinstance(terrain, Bumps):
        return (f"bumps H {float(terrain.bump_height):g} W {float(terrain.bump_width):g} density "
                f"{float(terrain.density):g} seed {int(np.asarray(terrain.seed))}, slope {float(terrain.slope):g}")
    return type(terrain).__name__


def _label(terrain, objective, dt, contact) -> str:
    g = objective.gait
    return (f"{ground_label(terrain)}, heading {math.degrees(objective.heading):g}°, {objective.n_cycles} × "
            f"(march {g.march_time:g} s + pause ≤ {g.max_pause:g} s), dt {dt:g} s, friction {float(contact.friction):g}")


def evaluate_command(source, scene: Scene) -> str:
    """The ``snakejax evaluate`` command that scores ``source`` on ``scene`` (its options cover
    the ground, heading, friction, stiffness, dt and the march/pause timing; any other objective
    setting is named after it)."""
    src = load_source(source)
    path = src.path / "best_controller.json" if src.path is not None and src.path.is_dir() else src.path
    what = str(path) if path is not None else (src.saved.name or "CONTROLLER.json")
    args = ["snakejax", "evaluate", what]
    t = scene.terrain
    if isinstance(t, Plane):
        if float(t.slope) != 0.0:
            args += ["--slope", f"{float(t.slope):g}"]
    elif isinstance(t, Bumps):
        args += ["--terrain", "bumps", "--slope", f"{float(t.slope):g}", "--bump-height", f"{float(t.bump_height):g}",
                 "--bump-width", f"{float(t.bump_width):g}", "--bump-density", f"{float(t.density):g}",
                 "--terrain-seed", str(int(np.asarray(t.seed)))]
    if scene.objective.heading:
        args += ["--heading", f"{math.degrees(scene.objective.heading):g}"]
    if float(scene.contact.friction) != float(ContactParams().friction):
        args += ["--friction", f"{float(scene.contact.friction):g}"]
    if float(scene.contact.stiffness) != float(ContactParams().stiffness):
        args += ["--stiffness", f"{float(scene.contact.stiffness):g}"]
    if scene.dt != DEFAULT_DT:
        args += ["--dt", f"{scene.dt:g}"]
    o, d = scene.objective, ObjectiveConfig()
    if o.gait.march_time != d.gait.march_time:
        args += ["--march-time", f"{o.gait.march_time:g}"]
    if o.gait.max_pause != d.gait.max_pause:
        args += ["--max-pause", f"{o.gait.max_pause:g}"]
    if o.n_cycles != d.n_cycles:
        args += ["--cycles", str(o.n_cycles)]
    cmd = " ".join(args)
    if dataclasses.replace(o.gait, march_time=d.gait.march_time, max_pause=d.gait.max_pause) != d.gait \
            or o.heading_penalty != d.heading_penalty:
        cmd += " (with this objective's other gait settings, which evaluate does not set)"
    return cmd
