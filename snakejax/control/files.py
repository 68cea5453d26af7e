"""Controller files: JSON holding a flat parameter vector, its layout and the worm it was learned for.

Format (``"format": "snakejax.controller"``, ``"version": 5``)::

    {
      "format": "snakejax.controller",
      "version": 5,
      "name": "lee2009",                     # optional label
      "n_nodes": 9,                          # N, tent functions per muscle
      "n_muscles": 3,
      "period": 0.736576,                    # s; must equal params[n_muscles*N]
      "period_bounds": [0.25, 1.25],         # s
      "amplitude": 80.0,                     # torque units
      "steer_muscles": [],                   # muscles with heading feedback (version 2)
      "steer_gain_max": 5.0,                 # per rad (version 2)
      "family": "tents",                     # "tents" or "wave" (version 3)
      "silent_muscles": [],                  # a wave's muscles without open-loop torque (version 4)
      "params": [w_00, ..., w_28, T, g...],  # n_muscles*N + 1 + n_steer numbers (snakejax.control.controller);
                                             # a wave: N weights, T, lag, g...
      "spec": {"n_segments": 10, ...},       # the WormSpec fields it was learned for
      "physics": {"dt": 0.001, ...},         # optional: the physics it was learned under (version 5)
      "task": {"terrain": "flat", ...}       # optional: the task it was learned for (version 5)
    }

``physics`` (:func:`physics_record`) names the body, the ground contact law, the step and
precision, with a ``fingerprint`` of all of it and the spec; ``task`` (:func:`task_record`) the
terrain, slope, bumps, heading and gait timing.  :func:`physics_changes` lists how another
setting differs from a file's, so a gait is never silently scored on another body.

Version 1 files (no steering fields), version 2 files (no family: tents), version 3 files
(no silent muscles) and version 4 files (no physics or task) still load, to the same
controller and the same score.

:func:`load_controller` raises ``FileNotFoundError`` for a missing file and ``ValueError``
naming the problem for anything else (not JSON, wrong format, missing or inconsistent
fields, out-of-bounds parameters, an invalid spec).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os

import numpy as np

from ..model.spec import WormSpec
from .controller import PRESETS, ControllerLayout

FORMAT = "snakejax.controller"
VERSION = 5
READABLE_VERSIONS = (1, 2, 3, 4, 5)
FAMILIES = ("tents", "wave")


@dataclasses.dataclass(frozen=True, eq=False)
class SavedController:
    """A controller with everything needed to evaluate it.

    Attributes:
        params: (n_params,) float64 flat vector.
        layout: its :class:`~snakejax.control.controller.ControllerLayout`.
        spec: the :class:`~snakejax.model.spec.WormSpec` it was learned for.
        name: a label (preset name or file stem).
        physics: the :func:`physics_record` it was learned under, or None (not recorded).
        task: the :func:`task_record` it was learned for, or None (not recorded).
    """

    params: np.ndarray
    layout: ControllerLayout
    spec: WormSpec
    name: str = ""
    physics: dict | None = None
    task: dict | None = None

    @property
    def period(self) -> float:
        return float(self.params[self.layout.period_index])


def spec_to_dict(spec: WormSpec) -> dict:
    """JSON-ready dict of a :class:`WormSpec` (tuples become lists)."""
    d = dataclasses.asdict(spec)
    return {k: ([list(r) for r in v] if isinstance(v, tuple) else v) for k, v in d.items()}


BODY_FIELDS_ABSENT = {"self_collision": False, "stop_law": "symmetric", "relief_contact": False}
"""The body a spec without these fields describes: files written before the worm was solid
were made, and are scored, with segments that pass through each other and the symmetric stop."""


def spec_from_dict(d) -> WormSpec:
    """Inverse of :func:`spec_to_dict`; unknown keys or invalid values raise ``ValueError``.

    A spec that lacks a field of :data:`BODY_FIELDS_ABSENT` gets that field's value there (the
    physics it was made with), not today's default."""
    if not isinstance(d, dict):
        raise ValueError(f"'spec' must be an object, got {type(d).__name__}")
    d = {**BODY_FIELDS_ABSENT, **d}
    known = {f.name for f in dataclasses.fields(WormSpec)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"'spec' has unknown fields {unknown}; known: {sorted(known)}")
    kw = {}
    for k, v in d.items():
        if k in ("joint_axes", "muscle_map") and v is not None:
            try:
                v = tuple(tuple(float(c) for c in row) for row in v)
            except (TypeError, ValueError) as e:
                raise ValueError(f"'spec.{k}' must be a list of lists of numbers: {e}") from None
        kw[k] = v
    try:
        return WormSpec(**kw)
    except TypeError as e:
        raise ValueError(f"invalid 'spec': {e}") from None


def physics_record(spec: WormSpec, contact, dt: float, dtype: str = "float32", model_ranges: str = "none") -> dict:
    """The physics a gait is made or scored under: the body, the ground contact law
    (:class:`~snakejax.model.system.ContactParams`), the segment contact law
    (:class:`~snakejax.model.system.SelfContact`, None without self-collision), the step (s)
    and precision, the model variations a training run drew every copy's model from
    (``model_ranges``, :class:`~snakejax.model.variation.ModelRanges` text; ``"none"``), and a
    ``fingerprint`` (12 hex digits) of these and every spec field."""
    rec = {
        "body": spec.body or "custom",
        "self_collision": bool(spec.self_collision),
        "relief_contact": bool(spec.relief_contact),
        "stop_law": spec.stop_law,
        "limit_stiffness": float(spec.limit_stiffness),
        "limit_damping": float(spec.limit_damping),
        "contact": {
            "law": f"penalty spring-damper, {contact.friction_model} friction",
            "stiffness": float(contact.stiffness), "damping": float(contact.damping),
            "friction": float(contact.friction), "tangential_stiffness": float(contact.tangential_stiffness),
            "tangential_damping": float(contact.tangential_damping),
        },
        "self_contact": None,
        "dt": float(dt),
        "dtype": str(dtype),
        "model_ranges": str(model_ranges),
    }
    if spec.self_collision:
        from ..model.system import SelfContact

        sc = SelfContact()
        rec["self_contact"] = {"law": "penalty spring-damper, velocity-regularised Coulomb friction",
                               "stiffness": float(sc.stiffness), "damping": float(sc.damping),
                               "friction": float(sc.friction)}
    text = json.dumps({"physics": rec, "spec": spec_to_dict(spec)}, sort_keys=True)
    rec["fingerprint"] = hashlib.sha256(text.encode()).hexdigest()[:12]
    return rec


def task_record(terrain: str, slope: float, heading_deg: float, march_time: float, max_pause: float,
                n_cycles: int, bumps: dict | None = None) -> dict:
    """The task a gait is made or scored for: terrain kind, slope, bump field (or None),
    target heading (degrees) and gait timing (s)."""
    return {"terrain": terrain, "slope": float(slope), "bumps": bumps, "heading_deg": float(heading_deg),
            "march_time": float(march_time), "max_pause": float(max_pause), "n_cycles": int(n_cycles)}


_SHOWN = {"body": "body", "self_collision": "self-collision", "relief_contact": "relief contact", "stop_law": "stops",
          "dt": "dt", "dtype": "precision", "terrain": "terrain", "slope": "slope", "bumps": "bumps", "heading_deg": "heading",
          "march_time": "march time", "max_pause": "max pause", "n_cycles": "cycles"}


def physics_changes(saved: SavedController, physics: dict | None = None, task: dict | None = None) -> list[str]:
    """How ``physics`` and ``task`` differ from what ``saved`` records, as short phrases
    (``"dt 0.001 -> 0.0005"``); [] when they agree or the file records nothing to compare."""
    out = []
    for mine, theirs in ((saved.physics, physics), (saved.task, task)):
        if mine is None or theirs is None:
            continue
        for key, label in _SHOWN.items():
            if key in mine and key in theirs and mine[key] != theirs[key]:
                out.append(f"{label} {_short(mine[key])} -> {_short(theirs[key])}")
        for law in ("contact", "self_contact"):
            a, b = mine.get(law), theirs.get(law)
            if isinstance(a, dict) and isinstance(b, dict):
                for key in sorted(set(a) & set(b)):
                    if a[key] != b[key]:
                        out.append(f"{law.replace('_', '-')} {key} {_short(a[key])} -> {_short(b[key])}")
    return out


def _short(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def controller_to_dict(
    params, layout: ControllerLayout | None = None, spec: WormSpec | None = None, name: str = "",
    physics: dict | None = None, task: dict | None = None,
) -> dict:
    """The JSON object for ``params`` (validated against ``layout``), with the ``physics`` and
    ``task`` records it was made with where given."""
    spec = WormSpec() if spec is None else spec
    layout = ControllerLayout(n_muscles=spec.n_muscles) if layout is None else layout
    if layout.n_muscles != spec.n_muscles:
        raise ValueError(f"layout has {layout.n_muscles} muscles but the spec has {spec.n_muscles}")
    theta = layout.validate(params)
    if theta.ndim != 1:
        raise ValueError(f"a controller file holds one vector of shape ({layout.n_params},), got {theta.shape}")
    return {
        "format": FORMAT,
        "version": VERSION,
        "name": name,
        "n_nodes": layout.n_nodes,
        "n_muscles": layout.n_muscles,
        "period": float(theta[layout.period_index]),
        "period_bounds": [layout.period_min, layout.period_max],
        "amplitude": layout.amplitude,
        "steer_muscles": list(layout.steer_muscles),
        "steer_gain_max": layout.steer_gain_max,
        "family": layout.family,
        "silent_muscles": list(layout.silent_muscles),
        "params": [float(x) for x in theta],
        "spec": spec_to_dict(spec),
        **({} if physics is None else {"physics": physics}),
        **({} if task is None else {"task": task}),
    }


def save_controller(
    path, params, layout: ControllerLayout | None = None, spec: WormSpec | None = None, name: str = "",
    physics: dict | None = None, task: dict | None = None,
) -> None:
    """Write ``params`` (validated) with its layout, spec and the records given to ``path`` as JSON."""
    d = controller_to_dict(params, layout, spec, name, physics=physics, task=task)
    with open(path, "w") as fh:
        json.dump(d, fh, indent=2)
        fh.write("\n")


def _number(d: dict, key: str, where: str) -> float:
    if key not in d:
        raise ValueError(f"{where}: missing field {key!r}")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where}: field {key!r} must be a finite number, got {v!r}")
    return float(v)


def _integer(d: dict, key: str, where: str) -> int:
    if key not in d:
        raise ValueError(f"{where}: missing field {key!r}")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ValueError(f"{where}: field {key!r} must be a positive integer, got {v!r}")
    return v


def controller_from_dict(d, where: str = "controller") -> SavedController:
    """Parse and check a controller JSON object (see module doc)."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(d).__name__}")
    if d.get("format") != FORMAT:
        raise ValueError(
            f"{where}: not a snakejax controller file ('format' must be {FORMAT!r}, got {d.get('format')!r})"
        )
    version = d.get("version")
    if version not in READABLE_VERSIONS:
        raise ValueError(
            f"{where}: unsupported version {version!r} (this snakejax reads versions {list(READABLE_VERSIONS)})"
        )
    if version == 1 and ("steer_muscles" in d or "steer_gain_max" in d):
        raise ValueError(f"{where}: steering fields need version 2")
    if version < 3 and "family" in d:
        raise ValueError(f"{where}: the 'family' field needs version 3")
    if version < 4 and "silent_muscles" in d:
        raise ValueError(f"{where}: the 'silent_muscles' field needs version 4")
    for key in ("physics", "task"):
        if key in d and version < 5:
            raise ValueError(f"{where}: the {key!r} field needs version 5")
        if key in d and not isinstance(d[key], dict):
            raise ValueError(f"{where}: {key!r} must be a JSON object, got {type(d[key]).__name__}")
    family = d.get("family", "tents")
    if family not in FAMILIES:
        raise ValueError(f"{where}: 'family' must be one of {list(FAMILIES)}, got {family!r}")
    n_nodes = _integer(d, "n_nodes", where)
    n_muscles = _integer(d, "n_muscles", where)
    period = _number(d, "period", where)
    bounds = d.get("period_bounds", [ControllerLayout.period_min, ControllerLayout.period_max])
    if not (isinstance(bounds, list) and len(bounds) == 2):
        raise ValueError(f"{where}: 'period_bounds' must be a list [min, max], got {bounds!r}")
    amplitude = _number(d, "amplitude", where) if "amplitude" in d else ControllerLayout.amplitude
    steer = d.get("steer_muscles", [])
    if not (isinstance(steer, list) and all(isinstance(k, int) and not isinstance(k, bool) for k in steer)):
        raise ValueError(f"{where}: 'steer_muscles' must be a list of muscle indices, got {steer!r}")
    gain_max = _number(d, "steer_gain_max", where) if "steer_gain_max" in d else ControllerLayout.steer_gain_max
    silent = d.get("silent_muscles", [])
    if not (isinstance(silent, list) and all(isinstance(k, int) and not isinstance(k, bool) for k in silent)):
        raise ValueError(f"{where}: 'silent_muscles' must be a list of muscle indices, got {silent!r}")
    try:
        layout = ControllerLayout(
            n_muscles=n_muscles,
            n_nodes=n_nodes,
            period_min=float(bounds[0]),
            period_max=float(bounds[1]),
            amplitude=amplitude,
            steer_muscles=tuple(steer),
            steer_gain_max=gain_max,
            wave=family == "wave",
            silent_muscles=tuple(silent),
        )
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: {e}") from None
    spec = spec_from_dict(d["spec"]) if "spec" in d else WormSpec()
    if spec.n_muscles != n_muscles:
        raise ValueError(f"{where}: 'n_muscles' = {n_muscles} but the spec has {spec.n_muscles} muscles")
    params = d.get("params")
    if not isinstance(params, list):
        raise ValueError(f"{where}: 'params' must be a list of {layout.n_params} numbers")
    if len(params) != layout.n_params:
        raise ValueError(
            f"{where}: 'params' has {len(params)} numbers, expected "
            + ("n_nodes + 2" if layout.wave else "n_muscles*n_nodes + 1")
            + (" + n_steer" if layout.n_steer else "") + f" = {layout.n_params}"
        )
    if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in params):
        raise ValueError(f"{where}: 'params' must hold only numbers")
    try:
        theta = layout.validate(np.asarray(params, dtype=float))
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None
    T = theta[layout.period_index]
    if not math.isclose(T, period, rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(f"{where}: 'period' = {period!r} disagrees with the period parameter {T!r}")
    return SavedController(params=theta, layout=layout, spec=spec, name=str(d.get("name", "")),
                           physics=d.get("physics"), task=d.get("task"))


def load_controller(path) -> SavedController:
    """Read a controller file (see module doc for the format and errors)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"controller file not found: {path}")
    try:
        with open(path, encoding="utf-8") as fh:
            d = json.load(fh)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a text file ({e})") from None
    sc = controller_from_dict(d, where=path)
    if not sc.name:
        sc = dataclasses.replace(sc, name=os.path.splitext(os.path.basename(path))[0])
    return sc


def resolve_controller(name_or_path: str) -> SavedController:
    """A preset name (e.g. ``"lee2009"``, for the default spec) or a path to a controller file."""
    if name_or_path in PRESETS:
        spec = WormSpec()
        return SavedController(
            params=PRESETS[name_or_path](),
            layout=ControllerLayout(n_muscles=spec.n_muscles),
            spec=spec,
            name=name_or_path,
        )
    if not name_or_path.endswith(".json") and not os.path.exists(name_or_path):
        raise ValueError(f"unknown controller {name_or_path!r}: not a preset ({', '.join(PRESETS)}) nor a file")
    return load_controller(name_or_path)
