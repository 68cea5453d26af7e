"""The defaults the commands show in ``--help``, written out so that ``--help`` needs no jax.

Each value has one source elsewhere (named beside it); ``tests/test_cli_errors.py`` checks that
they agree, so a changed source fails a test instead of a help text going stale.
"""

from __future__ import annotations

DEFAULT_DT = 5e-4  # snakejax.physics.simulate.DEFAULT_DT (= snakejax.engine.evaluate.DEFAULT_DT)
FRICTION = 1.0  # snakejax.model.system.ContactParams().friction
STIFFNESS = 5.0e3  # snakejax.model.system.ContactParams().stiffness
SHIPPED_RANGES = "stiffness=0.02:1,damping=0.5:1.5,friction=0.7:1.3,mass=0.8:1.2,torque=0.8:1.2"  # model.variation
BUMP_HEIGHT, BUMP_WIDTH, BUMP_DENSITY = 0.05, 0.5, 0.5  # snakejax.model.terrain
TERRAIN_KINDS = ("flat", "slope", "bumps")  # snakejax.model.terrain.TERRAIN_KINDS
PRESETS = ("lee2009",)  # snakejax.control.controller.PRESETS
STRATEGIES = ("restart", "metropolis", "cma-es", "snes")  # snakejax.search.anneal.ALL_STRATEGIES
AGGREGATES = ("mean", "min")  # snakejax.train.AGGREGATES
FAMILIES = ("muscles", "joints", "wave", "pitch-wave")  # snakejax.train.FAMILIES
BODIES = ("solid", "permeable")  # snakejax.model.spec.BODIES

TRAIN = {  # dataclasses.asdict(snakejax.train.TrainConfig())
    "strategy": "restart",
    "population": 64,
    "iterations": 15,
    "seed": 0,
    "slope": 0.0,
    "extra_slopes": (),
    "aggregate": "mean",
    "replicas": 4,
    "replica_noise": 1e-4,
    "common_nudges": True,
    "rescore": 16,
    "friction": FRICTION,
    "dt": DEFAULT_DT,
    "n_nodes": 9,
    "r0": 1.0,
    "cooling": 0.99,
    "neighbour_scale": 0.05,
    "temperature0": 0.05,
    "temperature_cooling": 0.97,
    "sigma0": 0.25,
    "march_time": 3.0,
    "max_pause": 2.0,
    "n_cycles": 3,
    "dtype": "float32",
    "terrain": "flat",
    "bump_height": BUMP_HEIGHT,
    "bump_width": BUMP_WIDTH,
    "bump_density": BUMP_DENSITY,
    "terrains": 1,
    "terrain_seed": 0,
    "joints": "pitch",
    "family": "muscles",
    "steer": False,
    "heading_deg": 0.0,
    "heading_penalty": 0.0,
    "init": (),
    "body": "solid",
    "relief_contact": True,
    "model_ranges": "none",
}
