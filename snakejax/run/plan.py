"""The plan of a training run: :class:`TrainConfig`, every setting that determines its result.

One flat, immutable record (one field per ``snakejax train`` flag, one line of the run folder's
``config.json``) validated once, when it is made: numbers are checked against their ranges,
names against their tables, and numpy or JAX scalars become Python numbers.  Everything a run
builds (the worm :class:`~snakejax.model.spec.WormSpec`, the controller layout, the objective,
the strategy's settings, the model-variation ranges, the physics and task records of its
files) is derived from it by a method, so the CLI, the Python API and a resumed run resolve the
same plan the same way.  :meth:`TrainConfig.digest` fingerprints it for checkpoints.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import inspect
import json
import math
import numbers
import pathlib

import numpy as np

from ..control.controller import DEFAULT_N_NODES, ControllerLayout
from ..control.files import physics_record, task_record
from ..control.gait import GaitConfig
from ..model.spec import BODIES, WormSpec, yaw_joints_of
from ..model.system import ContactParams
from ..model.terrain import BUMP_DENSITY, BUMP_HEIGHT, BUMP_WIDTH, make_terrain
from ..model.variation import ModelRanges
from ..physics.simulate import DEFAULT_DT
from ..search import anneal
from ..task.objective import ObjectiveConfig
from .folder import write_atomic

MAX_DT = 5e-3
"""The longest step a run may take (s): the ground's penalty springs (k = 5000 per point) need
several steps per oscillation; beyond it rollouts blow up."""
MAX_ROLLOUTS = 2**20
"""Most rollouts an iteration may score (population × replicas × terrains × slopes)."""
AGGREGATES = ("mean", "min")
FAMILIES = ("muscles", "joints", "wave", "pitch-wave")
"""Controller families (``--family``): the original's 3 muscles × N tents + T; one muscle per
joint × N tents + T; a travelling wave (one shared profile, a phase lag per joint, T); and on a
worm with yaw joints ``pitch-wave``, the wave on the pitch joints only (the yaw joints silent but for
the steering feedback)."""


def _plain(v) -> str:
    """A value for a message as a person types it: ``1.5``, not ``np.float64(1.5)``."""
    if hasattr(v, "item") and getattr(v, "shape", None) == ():
        with contextlib.suppress(Exception):
            v = v.item()
    if isinstance(v, (float, int, bool)) or v is None:
        return repr(v)
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, (tuple, list)):
        return "(" + ", ".join(_plain(x) for x in v) + ("," if len(v) == 1 else "") + ")"
    return str(v)


def _scalar(name: str, kind: str, v):
    """``v`` as the Python ``kind`` (int, float, bool, str) of field ``name``: numpy and JAX
    scalars (0-d arrays) are accepted, anything else of the wrong type is a ``ValueError``."""
    given = v
    if hasattr(v, "shape") and hasattr(v, "dtype"):
        if tuple(v.shape) != ():
            raise ValueError(f"{name} must be a scalar, got an array of shape {tuple(v.shape)}")
        v = v.item()
    ok = {
        "int": isinstance(v, numbers.Integral) and not isinstance(v, bool),
        "float": isinstance(v, numbers.Real) and not isinstance(v, bool),
        "bool": isinstance(v, bool),
        "str": isinstance(v, str),
    }[kind]
    if not ok:
        what = {"int": "an integer", "float": "a number", "bool": "True or False", "str": "a string"}[kind]
        raise ValueError(f"{name} must be {what}, got {_plain(given)} ({type(given).__name__})")
    return {"int": int, "float": float, "bool": bool, "str": str}[kind](v)


def _defaults(cls) -> dict:
    """Keyword defaults of ``cls.__init__`` (one source of each default)."""
    return {k: p.default for k, p in inspect.signature(cls.__init__).parameters.items() if p.default is not p.empty}


_ANNEAL = _defaults(anneal.AnnealConfig)
_CONTACT = _defaults(ContactParams)
STRATEGIES = anneal.ALL_STRATEGIES
@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that determines a training run's result (saved as ``config.json``).

    A flat record (one field a ``snakejax train`` flag, one line of ``config.json``) whose
    defaults are read from their one source: :class:`~snakejax.search.anneal.AnnealConfig`
    (population, r0, cooling, …), :class:`~snakejax.control.gait.GaitConfig` (march and
    pause times), :class:`~snakejax.task.objective.ObjectiveConfig` (cycles),
    :class:`~snakejax.model.system.ContactParams` (friction) and
    :data:`~snakejax.physics.simulate.DEFAULT_DT`.  :meth:`objective` and
    :meth:`anneal_config` build the nested configurations the search runs with.

    The default objective is the *expected* speed: every candidate is scored as the mean of
    ``replicas`` = 4 copies, its own parameters and three nudged by ``replica_noise`` of each
    box side, the nudges common to all candidates of an iteration (``common_nudges``), so they
    are compared on the same noise; ``replicas=1`` is the original's nominal search.  At the
    end the best is re-scored on ``rescore`` fresh nudged copies the search never saw (the
    expected speed ``summary.json`` reports, free of the winner's curse).

    The default budget (64 candidates × 15 iterations × 4 copies) finishes in a few minutes on
    2 cores; the original ran 105 candidates × 100 iterations, one rollout each.
    """

    strategy: str = "restart"
    population: int = _ANNEAL["population"]
    iterations: int = 15
    seed: int = 0
    slope: float = 0.0
    extra_slopes: tuple[float, ...] = ()
    aggregate: str = "mean"
    replicas: int = 4
    replica_noise: float = 1e-4
    common_nudges: bool = True
    rescore: int = 16
    friction: float = _CONTACT["friction"]
    dt: float = DEFAULT_DT
    n_nodes: int = DEFAULT_N_NODES
    r0: float = _ANNEAL["r0"]
    cooling: float = _ANNEAL["cooling"]
    neighbour_scale: float = _ANNEAL["neighbour_scale"]
    temperature0: float = _ANNEAL["temperature0"]
    temperature_cooling: float = _ANNEAL["temperature_cooling"]
    sigma0: float = _ANNEAL["sigma0"]
    march_time: float = GaitConfig.march_time
    max_pause: float = GaitConfig.max_pause
    n_cycles: int = ObjectiveConfig.n_cycles
    dtype: str = "float32"
    terrain: str = "flat"
    bump_height: float = BUMP_HEIGHT
    bump_width: float = BUMP_WIDTH
    bump_density: float = BUMP_DENSITY
    terrains: int = 1
    terrain_seed: int = 0
    joints: str = "pitch"
    family: str = "muscles"
    steer: bool = False
    heading_deg: float = 0.0
    heading_penalty: float = 0.0
    init: tuple[float, ...] = ()
    body: str = "solid"
    relief_contact: bool = True
    model_ranges: str = "none"

    def __post_init__(self):
        # numpy / JAX scalars become the Python numbers config.json holds
        for f in dataclasses.fields(self):
            if f.type in ("int", "float", "bool", "str"):
                object.__setattr__(self, f.name, _scalar(f.name, f.type, getattr(self, f.name)))
        extra = self.extra_slopes
        if isinstance(extra, (str, bytes)) or not hasattr(extra, "__iter__"):
            raise ValueError(f"extra_slopes must be a sequence of numbers, got {_plain(extra)}")
        object.__setattr__(self, "extra_slopes", tuple(_scalar("extra_slopes", "float", s) for s in extra))
        init = self.init
        if isinstance(init, (str, bytes)) or not hasattr(init, "__iter__"):
            raise ValueError(f"init must be a sequence of numbers (a controller's parameters), got {_plain(init)}")
        object.__setattr__(self, "init", tuple(_scalar("init", "float", x) for x in np.ravel(np.asarray(init, float))))
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy must be one of {list(STRATEGIES)}, got {self.strategy!r}")
        for name in ("population", "iterations", "n_nodes", "n_cycles", "replicas", "terrains"):
            v = getattr(self, name)
            if v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v}")
        if self.rescore < 0:
            raise ValueError(f"rescore must be an integer >= 0, got {self.rescore}")
        if self.strategy in anneal.EVOLUTION_STRATEGIES and self.population < 4:
            raise ValueError(f"population must be at least 4 for strategy {self.strategy!r}, got {self.population}")
        if self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be positive, got {self.dt}")
        if not all(np.isfinite(s) for s in self.slopes):
            raise ValueError(f"slopes must be finite, got {_plain(self.slopes)}")
        if not (np.isfinite(self.replica_noise) and self.replica_noise >= 0):
            raise ValueError(f"replica_noise must be finite and >= 0, got {self.replica_noise}")
        if self.aggregate not in AGGREGATES:
            raise ValueError(f"aggregate must be one of {AGGREGATES}, got {self.aggregate!r}")
        if not (np.isfinite(self.friction) and self.friction >= 0):
            raise ValueError(f"friction must be >= 0, got {self.friction}")
        for slope in self.slopes:
            if abs(slope) > self.friction:
                raise ValueError(
                    f"slope {slope} is beyond the friction cone (friction {self.friction}): where |slope| > "
                    f"friction the worm cannot stand, it slides down; keep |slope| <= {self.friction}")
        self.objective()  # range checks of the gait timing
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype!r}")
        self.anneal_config()  # range checks of the annealing hyperparameters
        for slope in self.slopes:
            self.terrain_for(slope)  # range checks of the terrain options
        if self.terrains > 1 and self.terrain != "bumps":
            raise ValueError(f"terrains={self.terrains} needs terrain 'bumps' (a plane has one field)")
        object.__setattr__(self, "model_ranges", self.ranges().text())  # canonical text, checked
        if self.body not in BODIES:
            raise ValueError(f"body must be one of {list(BODIES)}, got {self.body!r}")
        if self.dt > MAX_DT:
            raise ValueError(f"dt {self.dt:g} s is too long: the ground's contact springs need dt <= {MAX_DT:g} s "
                             "(a longer step blows the simulation up)")
        rollouts = self.population * self.replicas * self.terrains * len(self.slopes)
        if rollouts > MAX_ROLLOUTS:
            raise ValueError(f"population {self.population} × replicas {self.replicas} × terrains {self.terrains} × "
                             f"slopes {len(self.slopes)} = {rollouts:,} rollouts an iteration; at most "
                             f"{MAX_ROLLOUTS:,} fit in memory")
        if self.body == "solid" and self.dt > 1e-3:
            raise ValueError(f"dt {self.dt:g} s is too long for the solid body's stiff stops: use dt <= 0.001")
        if self.family not in FAMILIES:
            raise ValueError(f"family must be one of {list(FAMILIES)}, got {self.family!r}")
        if not isinstance(self.joints, str):
            raise ValueError(f"joints must be 'pitch', 'pitch-yaw' or 'yaw-at:J,K,...', got {_plain(self.joints)}")
        try:
            yaw_joints_of(self.joints, WormSpec().n_joints)
        except ValueError as e:
            raise ValueError(f"joints {e}") from None
        if self.family == "pitch-wave" and self.joints == "pitch":
            raise ValueError("family 'pitch-wave' plays the wave on the pitch joints of a worm with yaw joints: "
                             "use joints 'pitch-yaw' or 'yaw-at:J,K,...' (on a pitch-only worm it is the 'wave' "
                             "family)")
        spec = self.worm_spec()
        if self.steer and not spec.yaw_muscles:
            raise ValueError("steer needs yaw joints to steer with (joints 'pitch-yaw')")
        if not math.isfinite(self.heading_deg):
            raise ValueError(f"heading_deg must be finite, got {self.heading_deg}")
        if self.init:
            layout = self.layout(spec)
            if len(self.init) != layout.n_params:
                raise ValueError(f"init has {len(self.init)} parameters, the {self.family} family on joints "
                                 f"{self.joints!r}{' with steering' if self.steer else ''} has {layout.n_params}")
            anneal.check_start(np.asarray(self.init), *layout.bounds())

    def ranges(self) -> ModelRanges:
        """The model variations every copy is drawn from (:class:`~snakejax.model.variation.ModelRanges`
        of ``model_ranges``: ``"none"``, ``"shipped"`` or ``"name=lo:hi,…"``)."""
        try:
            return ModelRanges.parse(self.model_ranges)
        except ValueError as e:
            raise ValueError(f"model_ranges: {e}") from None

    def physics_record(self, spec: WormSpec | None = None) -> dict:
        """The physics the run trains under (:func:`snakejax.control.files.physics_record`)."""
        spec = self.worm_spec() if spec is None else spec
        return physics_record(spec, ContactParams(friction=self.friction), self.dt, self.dtype,
                              model_ranges=self.model_ranges)

    def task_record(self) -> dict:
        """The task the run trains for (:func:`snakejax.control.files.task_record`); several
        slopes are listed in ``slope`` order under ``"slopes"``."""
        bumps = (dict(height=self.bump_height, width=self.bump_width, density=self.bump_density,
                      first_seed=self.terrain_seed, fields=self.terrains) if self.terrain == "bumps" else None)
        kind = "slope" if self.terrain == "flat" and self.slope != 0.0 else self.terrain
        rec = task_record(kind, self.slope, self.heading_deg, self.march_time, self.max_pause, self.n_cycles, bumps)
        if self.extra_slopes:
            rec["slopes"] = list(self.slopes)
        return rec

    def terrain_for(self, slope: float):
        """The terrain of one training slope (seeded bumps start at ``terrain_seed``)."""
        kind = "slope" if (self.terrain == "flat" and slope != 0.0) else self.terrain
        return make_terrain(kind, slope, self.bump_height, self.bump_width, self.bump_density, self.terrain_seed)

    def worm_spec(self) -> WormSpec:
        """The worm of ``joints``: the original (``"pitch"``), :meth:`WormSpec.pitch_yaw` or
        :meth:`WormSpec.yaw_at` (``"yaw-at:J,K,…"``: 3 pitch muscles and one per yaw joint, at
        most 2); families other than ``"muscles"`` give every joint its own muscle (pitch-yaw: 5
        pitch and 4 yaw muscles)."""
        return dataclasses.replace(self._joint_spec().with_body(self.body), relief_contact=self.relief_contact)

    def _joint_spec(self) -> WormSpec:
        per_joint = self.family != "muscles"
        nj = WormSpec().n_joints
        if self.joints == "pitch":
            return WormSpec(n_muscles=nj) if per_joint else WormSpec()
        if self.joints == "pitch-yaw":
            return WormSpec.pitch_yaw(5, 4) if per_joint else WormSpec.pitch_yaw()
        yaw = yaw_joints_of(self.joints, nj)  # "yaw-at:J,K,..." (any other pattern is a ValueError)
        if per_joint:
            return WormSpec.yaw_at(yaw, nj - len(yaw), len(yaw))
        return WormSpec.yaw_at(yaw, 3, min(2, len(yaw)))

    def layout(self, spec: WormSpec | None = None) -> ControllerLayout:
        """The controller layout of ``family`` on ``spec`` (default :meth:`worm_spec`)."""
        spec = self.worm_spec() if spec is None else spec
        steer = spec.yaw_muscles if self.steer else ()
        return ControllerLayout(n_muscles=spec.n_muscles, n_nodes=self.n_nodes, steer_muscles=steer,
                                wave=self.family in ("wave", "pitch-wave"),
                                silent_muscles=spec.yaw_muscles if self.family == "pitch-wave" else ())

    @property
    def slopes(self) -> tuple[float, ...]:
        """Every terrain a candidate is scored on: ``slope`` then ``extra_slopes``."""
        return (float(self.slope), *(float(x) for x in self.extra_slopes))

    def objective(self) -> ObjectiveConfig:
        """The objective: ``n_cycles`` march/pause cycles with this run's timing, along ``heading_deg``."""
        return ObjectiveConfig(gait=GaitConfig(march_time=self.march_time, max_pause=self.max_pause),
                               n_cycles=self.n_cycles, heading=math.radians(self.heading_deg),
                               heading_penalty=self.heading_penalty)

    def anneal_config(self) -> anneal.AnnealConfig:
        return anneal.AnnealConfig(
            population=self.population,
            r0=self.r0,
            cooling=self.cooling,
            neighbour_scale=self.neighbour_scale,
            temperature0=self.temperature0,
            temperature_cooling=self.temperature_cooling,
            sigma0=self.sigma0,
        )

    def digest(self) -> str:
        """The settings' fingerprint a checkpoint carries: every field but ``iterations`` (a
        run may be extended; no draw or schedule depends on the total) and ``rescore`` (the
        final re-score does not touch the search)."""
        return self._digest(exclude=("iterations", "rescore"))

    def _digest(self, exclude=("rescore",)) -> str:
        # Fields added after a run folder was written do not change its digest at the value
        # those runs had.
        d = {k: v for k, v in dataclasses.asdict(self).items()
             if k not in exclude and not (k in _LATER_FIELDS and v == _LATER_FIELDS[k])}
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def digests(self) -> tuple[str, ...]:
        """The fingerprints a checkpoint of this config may carry: :meth:`digest`, and that of
        checkpoints written before ``iterations`` left it."""
        return self.digest(), self._digest()

    @classmethod
    def from_json(cls, path) -> TrainConfig:
        path = pathlib.Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no config.json in run folder {path.parent}")
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: corrupt config.json ({e})") from None
        return cls.from_dict(d, where=str(path))

    @classmethod
    def from_dict(cls, d, where: str = "config") -> TrainConfig:
        """The config of a ``config.json`` object (lists become tuples; fields added since the
        run was written take the values those runs had)."""
        known = {f.name for f in dataclasses.fields(cls)}
        if isinstance(d, dict):
            d = dict(d)
            for k, (off, why) in _RETIRED_FIELDS.items():
                if k in d and d.pop(k) != off:
                    raise ValueError(f"{where}: {k} is no longer an option: {why}")
        if not isinstance(d, dict) or set(d) - known:
            unknown = sorted(set(d) - known) if isinstance(d, dict) else []
            raise ValueError(f"{where}: not a snakejax TrainConfig (unknown fields {unknown})")
        d = dict(d)
        for k in ("extra_slopes", "init"):
            if isinstance(d.get(k), list):
                d[k] = tuple(d[k])
        for k, legacy in _LATER_FIELDS.items():  # a run written before the field existed
            d.setdefault(k, legacy)
        try:
            return cls(**d)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None

    def to_json(self, path) -> None:
        """Write this config as ``config.json`` (atomically)."""
        write_atomic(path, (json.dumps(dataclasses.asdict(self), indent=2) + "\n").encode())


_LATER_FIELDS = {
    **{f.name: f.default for f in dataclasses.fields(TrainConfig)
       if f.name in ("terrain", "bump_height", "bump_width", "bump_density", "terrains", "terrain_seed",
                     "joints", "steer", "heading_deg", "heading_penalty", "sigma0", "family", "init",
                     "model_ranges")},
    "common_nudges": False,  # runs before it nudged every candidate independently
    "body": "permeable",  # runs before it trained the permeable worm
    "relief_contact": False,  # runs before faces and edges felt the relief
}
"""Fields added after run folders were first written → the value those runs had (``config.json``
without the field loads with it, and the digest leaves it out at that value)."""

_RETIRED_FIELDS = {
    "model_variants": (False, "scoring every copy also at dt/2 and twice the contact stiffness is replaced by "
                              "model_ranges (e.g. 'stiffness=1:2')"),
    "soft_contact": (1.0, "scoring every copy also on softer ground is replaced by model_ranges "
                          "(e.g. 'stiffness=0.04:1')"),
}
"""Fields older run folders may hold → (the value that means "off", what replaced them): a
``config.json`` holding the off value loads; another value is refused, naming the replacement."""


