"""The protocol's numbers: :class:`Settings`, the ``--quick`` preset, the comparison objective."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class Settings:
    task: str = "short"
    seeds: int = 10
    tune_seeds: int = 1
    tune_fraction: float = 0.5
    allowance: int = 3
    budget: float = 200.0  # rollouts' worth per run
    dt: float = 2e-3
    dtype: str = "float32"
    chunk: int = 5
    population: int = 10  # annealing / ES population
    smooth_samples: int = 2  # fixed antithetic samples of the SAA-smoothed objective
    zo_samples: int = 8  # samples per Adam step with the zeroth-order estimator
    fo_samples: int = 2  # samples per Adam step with the first-order estimator
    # diagnostics
    diag_samples: int = 6  # perturbed copies per controller
    diag_sigma: float = 0.01  # their spread, fraction of each box side
    diag_directions: int = 4  # tangent directions
    diag_periods: float = 3.0  # longest horizon, in controller periods
    diag_dts: tuple = (1e-3, 2e-3, 4e-3)
    diag_stiffness: tuple = (0.5, 1.0, 2.0)  # × default contact stiffness
    cosine_sigmas: tuple = (0.003, 0.01, 0.03, 0.1)
    cosine_fo: int = 8
    cosine_zo: int = 96
    slice_scales: tuple = tuple(10.0**-k for k in range(9, 0, -1))
    slice_dense: tuple = (1e-6, 1e-3, 1e-1)
    slice_dense_points: int = 21
    slice_directions: int = 2
    original_full: bool = True  # slices on the original's 15-s objective (else a 1.5-s one)
    segments: int = 10
    methods: tuple | None = None
    gradient_factor: float | None = None  # None: measure; a number: charge exactly that
    quick: bool = False

    def objective(self):
        from snakejax.control.gait import GaitConfig
        from snakejax.task.objective import ObjectiveConfig

        timing = {"short": (0.5, 0.3), "long": (1.5, 0.5)}[self.task]
        return ObjectiveConfig(GaitConfig(march_time=timing[0], max_pause=timing[1], pause="pd", switching="smooth"), 1)

    @classmethod
    def from_summary(cls, settings: dict) -> Settings:
        """The settings back from ``results.json`` (JSON lists → tuples)."""
        st = {k: tuple(v) if isinstance(v, list) else v for k, v in settings.items()}
        return cls(**st)


QUICK = dict(
    seeds=2,
    tune_seeds=1,
    tune_fraction=1.0,
    allowance=2,
    budget=36.0,
    chunk=2,
    population=4,
    diag_samples=3,
    diag_directions=2,
    diag_periods=1.0,
    diag_dts=(2e-3, 4e-3),
    diag_stiffness=(1.0, 2.0),
    cosine_sigmas=(0.01, 0.1),
    cosine_fo=2,
    cosine_zo=8,
    slice_scales=(1e-9, 1e-6, 1e-3, 1e-1),
    slice_dense=(1e-3, 1e-1),
    slice_dense_points=5,
    slice_directions=1,
    original_full=False,
    quick=True,
)
"""``--quick``: the whole pipeline in minutes (its numbers mean little)."""


def settings_from_args(args) -> Settings:
    """:class:`Settings` from the command line (``--quick`` preset, then explicit flags)."""
    s = Settings(task=args.task)
    if args.quick:
        s = dataclasses.replace(s, **QUICK)
    for name in ("seeds", "tune_seeds", "allowance", "chunk", "population", "segments"):
        v = getattr(args, name, None)
        if v is not None:
            s = dataclasses.replace(s, **{name: v})
    if args.budget is not None:
        s = dataclasses.replace(s, budget=float(args.budget))
    if args.gradient_factor is not None:
        if not args.gradient_factor > 0:
            raise SystemExit("--gradient-factor must be positive")
        s = dataclasses.replace(s, gradient_factor=float(args.gradient_factor))
    if args.tune_fraction is not None:
        s = dataclasses.replace(s, tune_fraction=float(args.tune_fraction))
    if args.methods:
        s = dataclasses.replace(s, methods=tuple(m.strip() for m in args.methods.split(",") if m.strip()))
    if s.seeds < 1 or s.tune_seeds < 0 or s.allowance < 1 or s.budget <= 0 or not 0 < s.tune_fraction <= 1:
        raise SystemExit(
            "--seeds, --allowance and --budget must be positive, --tune-seeds >= 0, 0 < --tune-fraction <= 1"
        )
    return s
