"""The main job: learn a gait with batched simulated annealing (``snakejax train``).

A run folder holds::

    config.json            the TrainConfig (resume reads it back)
    checkpoint.npz         annealing state + history after the last finished iteration
    history.csv            one row per iteration (best, population mean/spread, r, budget, wall time)
    best_controller.json   the best controller (the format ``snakejax evaluate`` reads)
    learning_curve.png     best and population scores vs iteration
    controls.png           the three muscles' torque over one period
    gait.png               side-view snapshots and centre-of-mass advance of the best gait
    gait.gif               animation of the best gait
    summary.json           final numbers

Resuming (``--resume RUN``) continues from the checkpoint.  Every random draw is keyed by
(seed, iteration) and no schedule depends on the total, so a run that was killed and resumed
ends with exactly the result of an uninterrupted run, and a run resumed with more iterations
ends exactly as a run asked for that many from the start.

A run holds an exclusive lock on its folder (``.lock``, an ``flock`` holding the owner's
pid) from start to end: a second run into the same folder is refused at once
(:class:`RunFolderBusy`); the lock goes with the process, however it ends.  Every file is
written to a temporary name of this process (``checkpoint.<pid>.tmp.npz``) and renamed over
the old one (``os.replace``), so a reader or a kill never sees half a file.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import inspect
import io
import json
import math
import numbers
import os
import pathlib
import sys
import time
import types

try:
    import fcntl
except ImportError:  # not POSIX: run folders are not locked
    fcntl = None

import jax
import jax.numpy as jnp
import numpy as np

from .control.controller import DEFAULT_N_NODES, ControllerLayout
from .control.files import controller_to_dict, physics_record, task_record
from .control.gait import GaitConfig
from .model.spec import BODIES, WormSpec, yaw_joints_of
from .model.system import ContactParams
from .model.terrain import BUMP_DENSITY, BUMP_HEIGHT, BUMP_WIDTH, make_terrain
from .model.variation import ModelRanges
from .search import anneal
from .task import distributed
from .task.evaluate import DEFAULT_DT
from .task.objective import ObjectiveConfig, horizon_steps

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
CHECKPOINT_VERSION = 1
HISTORY_FIELDS = (
    "iteration",
    "best_speed",
    "best_se",
    "population_mean",
    "population_std",
    "valid_fraction",
    "r",
    "temperature",
    "evaluations",
    "sim_steps",
    "wall_time",
)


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
        return self._joint_spec().with_body(self.body)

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
        _write_atomic(path, (json.dumps(dataclasses.asdict(self), indent=2) + "\n").encode())


_LATER_FIELDS = {
    **{f.name: f.default for f in dataclasses.fields(TrainConfig)
       if f.name in ("terrain", "bump_height", "bump_width", "bump_density", "terrains", "terrain_seed",
                     "joints", "steer", "heading_deg", "heading_penalty", "sigma0", "family", "init",
                     "model_ranges")},
    "common_nudges": False,  # runs before it nudged every candidate independently
    "body": "permeable",  # runs before it trained the permeable worm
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


class Trainer:
    """Runs annealing on the worm, one jitted ask/tell per iteration, with checkpoints."""

    def __init__(self, config: TrainConfig, spec: WormSpec | None = None):
        self.config = config
        self.spec = config.worm_spec() if spec is None else spec
        self.layout = config.layout(self.spec)
        self.objective = config.objective()
        self.n_steps = horizon_steps(self.objective, config.dt)
        self.model_ranges = config.ranges()
        lo, hi = self.layout.bounds()
        f = jnp.dtype(config.dtype)
        self.strategy = anneal.make_strategy(config.strategy, jnp.asarray(lo, f), jnp.asarray(hi, f),
                                             population=config.population,
                                             start=np.asarray(config.init) if config.init else None)
        self.acfg = jax.tree_util.tree_map(
            lambda x: x.astype(f) if eqx_is_float(x) else x, config.anneal_config()
        )
        self.key = jax.random.PRNGKey(config.seed)
        self._ask = jax.jit(lambda k, st: self.strategy.ask(k, st, self.acfg))
        self._tell = jax.jit(lambda k, st, pop, s, v: self.strategy.tell(k, st, pop, s, v, self.acfg))
        self.best_se = float("nan")  # standard error of the best-so-far's score (host side)

    @property
    def steps_per_candidate(self) -> int:
        """Simulated steps spent on one candidate: horizon × replicas × slopes × terrains."""
        return self.n_steps * self.config.replicas * len(self.config.slopes) * self.config.terrains

    def init_state(self) -> anneal.AnnealState:
        return self.strategy.init(anneal.init_key(self.key), self.acfg)

    def evaluate(self, population: np.ndarray, iteration: int = 0):
        """Score (K, P) candidates; returns (scores (K,), valid (K,)).  See :meth:`score`."""
        mean, valid, _ = self.score(population, iteration)
        return mean, valid

    def score(self, population: np.ndarray, iteration: int = 0):
        """Score (K, P) candidates on every slope; returns (mean (K,), valid (K,), se (K,)).

        With several slopes a copy's score is their mean (or min, ``aggregate="min"``: the
        worst case) and it is valid only if valid on every slope.  With ``replicas = R > 1``
        every candidate is scored as the mean of R copies: itself and R − 1 copies whose
        parameters are nudged by ``replica_noise`` (Gaussian, relative to each box side, drawn
        from (seed, iteration), so resumes repeat them; with ``common_nudges`` the same R − 1
        nudges for every candidate, so candidates are compared on common noise): an estimate
        of the *expected* speed under the rollouts' chaos, which one chaotic rollout overstates
        for the lucky candidates a search selects.  With ``model_ranges`` every copy (the
        first too) also runs its own model variation drawn from them (common to all candidates
        with ``common_nudges``, like the nudges).  ``se`` is that mean's standard error
        (std over the copies / √R; NaN for R = 1).  With ``terrains = K > 1`` (bumps) every
        copy is scored on K seeded fields and averaged (domain randomisation), valid only if
        valid on all.
        """
        theta = np.clip(np.asarray(population, np.float64), *self.layout.bounds())
        K, R = theta.shape[0], self.config.replicas
        if R > 1:
            rng = np.random.default_rng([self.config.seed, int(iteration), 0x5EED])
            shape = (R - 1, 1 if self.config.common_nudges else K, theta.shape[1])
            theta = np.concatenate([theta, self.nudged(theta, rng.standard_normal(shape)).reshape(-1, theta.shape[1])])
        factors = None
        if not self.model_ranges.is_nominal:  # a stream of its own: nudges stay what they were
            rng = np.random.default_rng([self.config.seed, int(iteration), 0x30DE1])
            n = R if self.config.common_nudges else R * K
            factors = self.model_ranges.draw(rng, n).reshape(R, -1, 5)
            factors = np.broadcast_to(factors, (R, K, 5)).reshape(R * K, 5)
        agg, ok = self.score_copies(theta, factors)
        agg, ok = agg.reshape(R, K), ok.reshape(R, K)
        se = agg.std(0, ddof=1) / math.sqrt(R) if R > 1 else np.full(K, np.nan)
        return agg.mean(0), ok.all(0), se

    def nudged(self, theta: np.ndarray, z: np.ndarray) -> np.ndarray:
        """``theta`` (K, P) nudged by standard normals ``z`` (..., K or 1, P): ``replica_noise``
        of each box side, clipped to the box."""
        lo, hi = self.layout.bounds()
        return np.clip(theta[None] + self.config.replica_noise * (hi - lo) * z, lo, hi)

    def score_copies(self, theta: np.ndarray, factors: np.ndarray | None = None):
        """One score per row of ``theta`` (n, P), each run with its row of model ``factors``
        (n, 5) (None: the model itself): the mean over the terrains, then the slopes combined
        by ``aggregate`` (mean, or min: the worst case); returns (scores (n,), valid (n,))."""
        scores, valid = [], []
        for slope in self.config.slopes:
            out = distributed.shared_evaluate(  # each process of a multi-process run scores its share
                theta,
                spec=self.spec,
                terrain=self.config.terrain_for(slope),
                terrains=self.config.terrains,
                friction=self.config.friction,
                dt=self.config.dt,
                config=self.objective,
                layout=self.layout,
                dtype=self.config.dtype,
                n_steps=self.n_steps,
                variation=factors,
            )
            sc, ok = np.asarray(out.score, np.float64), np.asarray(out.valid)
            if self.config.terrains > 1:  # (n, n_terrains): mean over the fields
                sc, ok = sc.mean(-1), ok.all(-1)
            scores.append(sc)
            valid.append(ok)
        scores, valid = np.stack(scores), np.stack(valid)  # (n_slopes, n)
        agg = scores.mean(0) if self.config.aggregate == "mean" else scores.min(0)
        return agg, valid.all(0)

    def rescore(self, theta: np.ndarray) -> dict:
        """The expected speed of one controller ``theta`` (P,), measured afresh: its nominal
        score (the model itself) and the mean of ``config.rescore`` nudged copies drawn from a
        stream the search never used (seed, ``0xF4E5``), each in a model variation of its own
        where ``model_ranges`` are set, so a winner selected on its training copies is not
        flattered by them.  Blown-up or fallen copies count as invalid (score 0 when fallen,
        as the objective scores them; blown-up copies are left out and counted)."""
        theta = np.clip(np.asarray(theta, np.float64), *self.layout.bounds())[None]
        n = self.config.rescore
        rng = np.random.default_rng([self.config.seed, 0xF4E5])
        copies = self.nudged(theta, rng.standard_normal((n, 1, theta.shape[1]))).reshape(n, -1) if n else theta[:0]
        factors = None
        if not self.model_ranges.is_nominal:
            draws = self.model_ranges.draw(np.random.default_rng([self.config.seed, 0xF4E5, 0x30DE1]), n)
            factors = np.concatenate([np.ones((1, 5)), draws])
        sc, ok = self.score_copies(np.concatenate([theta, copies]), factors)
        nominal, sc, ok = float(sc[0]), sc[1:], ok[1:]
        good = sc[ok]
        out = dict(nominal=nominal, copies=n, valid_copies=int(ok.sum()), noise=self.config.replica_noise,
                   model_ranges=self.config.model_ranges)
        if good.size:
            std = float(good.std(ddof=1)) if good.size > 1 else float("nan")
            out.update(mean=float(good.mean()), std=std, se=std / math.sqrt(good.size))
        else:
            out.update(mean=float("nan"), std=float("nan"), se=float("nan"))
        return out

    def iterate(self, state: anneal.AnnealState):
        """One iteration: returns (new state, history row without wall time)."""
        k_ask, k_tell = anneal.iteration_keys(self.key, state.iteration)
        pop = self._ask(k_ask, state)
        agg, valid, se = self.score(np.asarray(pop), int(state.iteration))
        scores = np.where(valid, agg, np.nan)
        f = pop.dtype
        new = self._tell(k_tell, state, pop, jnp.asarray(scores, f), jnp.asarray(valid))
        ok = np.isfinite(scores)
        if float(new.best_score) != float(state.best_score) and ok.any():  # a new best: this iteration's argmax
            self.best_se = float(se[int(np.nanargmax(np.where(ok, scores, -np.inf)))])
        row = dict(
            iteration=int(new.iteration),
            best_speed=float(new.best_score),
            best_se=self.best_se,
            population_mean=float(np.mean(scores[ok])) if ok.any() else float("nan"),
            population_std=float(np.std(scores[ok])) if ok.any() else float("nan"),
            valid_fraction=float(ok.mean()),
            r=float(new.r),
            temperature=float(new.temperature),
            evaluations=int(new.evaluations),
            sim_steps=int(new.evaluations) * self.steps_per_candidate,
        )
        return new, row


def eqx_is_float(x) -> bool:
    return hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating)


# -- checkpoints -------------------------------------------------------------------------


_STATE_FIELDS = tuple(k for k in anneal.AnnealState.__dataclass_fields__ if k != "extra")
_LATER_HISTORY = ("best_se",)


def save_checkpoint(path: pathlib.Path, config: TrainConfig, state: anneal.AnnealState, history: list[dict]):
    arrays = {f"state_{k}": np.asarray(getattr(state, k)) for k in _STATE_FIELDS}
    for i, leaf in enumerate(jax.tree_util.tree_leaves(state.extra)):  # a strategy's own state
        arrays[f"state_extra_{i}"] = np.asarray(leaf)
    for k in HISTORY_FIELDS:
        arrays[f"history_{k}"] = np.asarray([row[k] for row in history], dtype=np.float64)
    arrays["version"] = np.asarray(CHECKPOINT_VERSION)
    arrays["digest"] = np.asarray(config.digest())
    _write_atomic(path, lambda fh: np.savez(fh, **arrays))


def load_checkpoint(path: pathlib.Path, config: TrainConfig, template: anneal.AnnealState):
    """Read a checkpoint back, checking it belongs to ``config`` and has the right shapes."""
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise
    except Exception as e:  # zipfile / format errors
        raise ValueError(f"{path}: corrupt checkpoint ({type(e).__name__}: {e})") from None
    if int(data.get("version", -1)) != CHECKPOINT_VERSION:
        raise ValueError(f"{path}: unsupported checkpoint version {data.get('version')}")
    if str(data.get("digest")) not in config.digests():
        raise ValueError(f"{path}: checkpoint does not match this run's config.json (different settings)")
    fields = {}
    for k in _STATE_FIELDS:
        ref = getattr(template, k)
        arr = data.get(f"state_{k}")
        if arr is None or arr.shape != ref.shape:
            raise ValueError(f"{path}: checkpoint field {k} missing or of wrong shape")
        fields[k] = jnp.asarray(arr, ref.dtype)
    refs, treedef = jax.tree_util.tree_flatten(template.extra)
    leaves = []
    for i, ref in enumerate(refs):
        arr = data.get(f"state_extra_{i}")
        if arr is None or arr.shape != np.shape(ref):
            raise ValueError(f"{path}: checkpoint strategy state {i} missing or of wrong shape")
        leaves.append(jnp.asarray(arr, jnp.asarray(ref).dtype))
    state = anneal.AnnealState(**fields, extra=jax.tree_util.tree_unflatten(treedef, leaves))
    n = int(state.iteration)
    history = []
    for i in range(n):
        row = {}
        for k in HISTORY_FIELDS:
            col = data.get(f"history_{k}")
            if col is None and k in _LATER_HISTORY:  # a checkpoint written before the column
                col = np.full(n, np.nan)
            if col is None or col.shape != (n,):
                raise ValueError(f"{path}: checkpoint history column {k} missing or inconsistent")
            v = float(col[i])
            row[k] = int(v) if k in ("iteration", "evaluations", "sim_steps") else v
        history.append(row)
    return state, history


def write_history(path: pathlib.Path, history: list[dict]):
    text = io.StringIO(newline="")
    w = csv.DictWriter(text, fieldnames=HISTORY_FIELDS)
    w.writeheader()
    w.writerows(history)
    _write_atomic(path, text.getvalue().encode())


def temporary_name(path) -> pathlib.Path:
    """This process's temporary file for ``path``: ``<stem>.<pid>.tmp<suffix>`` beside it, so
    two processes never write the same temporary file."""
    path = pathlib.Path(path)
    return path.with_name(f"{path.stem}.{os.getpid()}.tmp{path.suffix}")


def _write_atomic(path, content) -> None:
    """Write ``content`` (bytes, or a function of the open binary file) to ``path`` through
    :func:`temporary_name` and ``os.replace``: readers see the old file or the new one."""
    path = pathlib.Path(path)
    if not distributed.current().is_main:  # a multi-process run: process 0 writes the run folder
        return
    tmp = temporary_name(path)
    try:
        with open(tmp, "wb") as fh:
            if isinstance(content, bytes):
                fh.write(content)
            else:
                content(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


# -- the run folder ----------------------------------------------------------------------

LOCK_NAME = ".lock"


class RunFolderBusy(OSError):
    """Another process holds the run folder's lock (the message names its pid)."""


@contextlib.contextmanager
def lock_run_folder(out):
    """Hold the exclusive lock of run folder ``out`` (``out/.lock``, which then holds this
    pid) for the ``with`` block; :class:`RunFolderBusy` at once if another process holds it.

    The lock is an ``flock`` on the open file, so the kernel lets it go when the holder ends,
    however it ends (a killed run's folder can be resumed at once).  The file stays.
    """
    out = pathlib.Path(out)
    if fcntl is None:
        yield
        return
    fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            raise RunFolderBusy(
                f"run folder {out} is in use by another snakejax train (pid {holder}); "
                f"wait for it to end or choose another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield
        finally:
            os.ftruncate(fd, 0)
    finally:
        os.close(fd)  # releases the lock


def check_run_folder(out, flag: str | None = None) -> pathlib.Path:
    """``out`` must be a run folder: an existing folder holding ``config.json``.  Errors name
    ``flag`` and the value as typed where one is given (the CLI's ``--resume``)."""
    path = pathlib.Path(out)
    what = f"{flag} {out}" if flag else str(out)
    if not path.exists():
        raise FileNotFoundError(f"{what}: run folder does not exist")
    if not path.is_dir():
        raise NotADirectoryError(f"{what}: is not a run folder (it is a file)")
    if not (path / "config.json").is_file():
        raise FileNotFoundError(f"{what}: is not a run folder (it holds no config.json)")
    return path


# -- the run -----------------------------------------------------------------------------


def _clock(seconds: float) -> str:
    """``42 s``, ``3:07`` or ``1:02:09``."""
    seconds = max(0.0, float(seconds))
    if seconds < 60:
        return f"{seconds:.0f} s"
    m, sec = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


def _se(se) -> str:
    """`` ± 0.012`` for a finite standard error, else nothing."""
    return f" ± {se:.3f}" if se is not None and math.isfinite(se) else ""


class _Progress:
    """What a person watching ``snakejax train`` reads on stderr: the compile, one line an
    iteration (best, speed, elapsed, ETA), the figures.  The ETA leaves out the first
    iteration of this process, which includes the compile."""

    def __init__(self, total: int, enabled: bool = True):
        self.total, self.enabled = total, enabled
        self.tty = sys.stderr.isatty()
        self.start = time.perf_counter()
        self.times: list[float] = []

    def say(self, text: str):
        if self.enabled:
            if self.tty and self.times:
                print(file=sys.stderr)
            print(text, file=sys.stderr, flush=True)

    def update(self, row: dict, elapsed: float, population: int):
        self.times.append(elapsed)
        if not self.enabled:
            return
        i = row["iteration"]
        width = 24
        done = int(width * i / self.total)
        bar = "#" * done + "-" * (width - done)
        steady = self.times[1:] or self.times
        eta = (self.total - i) * sum(steady) / len(steady)
        msg = (
            f"[{bar}] iter {i}/{self.total}  best {row['best_speed']:.4f}{_se(row.get('best_se'))} units/s  "
            f"{population / max(elapsed, 1e-9):.1f} evals/s  elapsed {_clock(time.perf_counter() - self.start)}  "
            f"ETA {_clock(eta)}"
        )
        print(("\r" if self.tty else "") + msg, end="" if self.tty else "\n", file=sys.stderr, flush=True)

    def close(self):
        if self.enabled and self.tty and self.times:
            print(file=sys.stderr)
        self.times = []


ARTIFACTS = ("config.json", "checkpoint.npz", "history.csv", "best_controller.json", "learning_curve.png",
             "controls.png", "gait.png", "gait.gif", "view.html", "summary.json")
FIGURES = ("learning_curve.png", "controls.png", "gait.png", "gait.gif", "view.html")


def train(config: TrainConfig | None, out, resume: bool = False, progress: bool = True, figures: bool = True,
          iterations: int | None = None) -> dict:
    """Run (or resume) training into the folder ``out``; returns the summary dict.

    The folder is locked for the whole run (:func:`lock_run_folder`): a second run into it
    raises :class:`RunFolderBusy` naming the holder's pid.  A new run refuses a folder that
    already holds one.  With ``resume`` the settings are the folder's ``config.json`` (``config``
    is not used; it may be None) and ``iterations``, if given, is how many iterations the run
    ends with: at least those done; more extend it, to exactly what a run asked for that many
    from the start gives.  The summary's ``artifacts`` lists the files written.
    """
    out = pathlib.Path(out)
    main = distributed.current().is_main  # only process 0 of a multi-process run writes (or locks) the folder
    if resume:
        check_run_folder(out)
    else:
        if config is None:
            raise ValueError("a new run needs a TrainConfig")
        if out.exists() and not out.is_dir():
            raise NotADirectoryError(f"{out} is a file, not a run folder")
        if main:
            out.mkdir(parents=True, exist_ok=True)
    if iterations is not None:
        if not resume:
            raise ValueError("iterations= extends a resumed run; a new run takes config.iterations")
        iterations = _scalar("iterations", "int", iterations)
        if iterations < 1:
            raise ValueError(f"iterations must be a positive integer, got {iterations}")
    with lock_run_folder(out) if main else contextlib.nullcontext():
        return _train(config, out, resume, progress and main, figures and main, iterations)


def _train(config, out: pathlib.Path, resume: bool, progress: bool, figures: bool, iterations) -> dict:
    ckpt = out / "checkpoint.npz"
    written: list[str] = []
    if resume:
        saved = TrainConfig.from_json(out / "config.json")
    elif ckpt.exists():
        raise ValueError(f"{out} already holds a run; use --resume {out} or choose another --out")
    else:
        saved = config
        saved.to_json(out / "config.json")
        written.append("config.json")
    trainer = Trainer(saved)
    state = trainer.init_state()
    history: list[dict] = []
    if resume and ckpt.exists():
        state, history = load_checkpoint(ckpt, saved, state)
        if history:
            trainer.best_se = history[-1]["best_se"]
    done = int(state.iteration)
    distributed.agree(f"{saved.digest()} {done}", "the run's settings and iterations done")
    target = saved.iterations if iterations is None else iterations
    if target < done:
        raise ValueError(f"{out} has done {done} iterations; it cannot end at --iterations {target} (give >= {done})")
    if target != saved.iterations:
        config = dataclasses.replace(saved, iterations=target)
        config.to_json(out / "config.json")
        written.append("config.json")
    else:
        config = saved
    bar = _Progress(config.iterations, progress)
    if done < config.iterations:
        bar.say(f"compiling... (iteration {done + 1} of {config.iterations} includes the one-time compile)")
    t_prev = history[-1]["wall_time"] if history else 0.0
    while int(state.iteration) < config.iterations:
        t0 = time.perf_counter()
        state, row = trainer.iterate(state)
        elapsed = time.perf_counter() - t0
        row["wall_time"] = t_prev + elapsed
        t_prev = row["wall_time"]
        history.append(row)
        save_checkpoint(ckpt, config, state, history)
        write_history(out / "history.csv", history)
        bar.update(row, elapsed, config.population)
    bar.close()
    write_history(out / "history.csv", history)
    written += ["checkpoint.npz"] if done < config.iterations else []
    written.append("history.csv")
    best = np.asarray(state.best_params, np.float64)
    best = np.clip(best, *trainer.layout.bounds())
    expected = None
    if config.rescore:
        bar.say(f"re-scoring the best on {config.rescore} fresh nudged copies...")
        expected = trainer.rescore(best)
    controller = controller_to_dict(best, trainer.layout, trainer.spec, name=f"train-seed{config.seed}",
                                    physics=config.physics_record(trainer.spec), task=config.task_record())
    _write_atomic(out / "best_controller.json", (json.dumps(controller, indent=2) + "\n").encode())
    written.append("best_controller.json")
    if figures:
        from .viz import figures as fig

        bar.say("writing figures and GIF...")
        fig.learning_curve(history, out / "learning_curve.png")
        fig.control_functions(best, trainer.layout, out / "controls.png")
        fig.gait_artifacts(best, trainer.layout, trainer.spec, trainer.objective, config, out)
        from .viz.view import write_view
        write_view(out, out / "view.html")  # the interactive 3D page of the best gait
        written += list(FIGURES)
    written.append("summary.json")
    summary = dict(
        run_dir=str(out),
        best_speed=float(state.best_score),
        best_se=trainer.best_se,
        objective="expected" if config.replicas > 1 else "nominal",
        expected=expected,
        best_body_lengths_per_s=float(state.best_score) / trainer.spec.length,
        best_controller=str(out / "best_controller.json"),
        iterations=int(state.iteration),
        evaluations=int(state.evaluations),
        sim_steps=int(state.evaluations) * trainer.steps_per_candidate,
        wall_time=t_prev,
        artifacts=[str(out / name) for name in ARTIFACTS if name in written],
        config=dataclasses.asdict(config),
    )
    _write_atomic(out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
    shared = distributed.from_main(json.dumps(summary).encode())  # a multi-process run: process 0's summary
    return summary if distributed.current().is_main else json.loads(shared)


class _CallableModule(types.ModuleType):
    """``snakejax.train`` is this module and, called, its :func:`train` (``snakejax.train(config,
    out)``): the package exports ``train``, a name the submodule also binds."""

    def __call__(self, *args, **kwargs):
        return train(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
