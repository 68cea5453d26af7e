"""Can gradients learn the gait faster than annealing, and where does chaos defeat them?

    python experiments/gradient_vs_annealing.py [--out results/gradient_vs_annealing] [--quick]
        [--seeds 10] [--budget 200] [--task short|long] [--methods a,b,...]

Protocol
--------
* **One objective for every method**: the smooth gait (``GaitConfig(pause="pd",
  switching="smooth")``), one march/pause cycle (``--task short``: 0.5-s march + 0.3-s
  pause, 404 steps at dt = 2 ms; ``--task long``: 1.5 s + 0.5 s).  Every method maximises
  the smooth ``surrogate``; what is reported is the original's ``score`` (speed, 0 if the
  worm fell) of the best controller each run *evaluated* within its budget (the quantity
  annealing reports), and, beside it, the surrogate at the solution the library returned.
* **Equal budgets in simulated steps**: ``--budget`` rollouts' worth per run.  All
  rollouts go through one :class:`snakejax.search.ledger.Ledger` (compiled once, on the host),
  which records every evaluation; a value-and-gradient is charged at the gradient/forward
  cost ratio the script measures on its own compiled programs at start-up, and each run's
  record is cut at exactly the budget.  Learning curves are drawn from that record against
  charged steps and against wall-clock (see Outputs).
* **The same hyperparameter allowance per method**: ``--allowance`` configurations (3; 2
  with ``--quick``) from a fixed grid per method, each run on ``--tune-seeds`` separate
  seeds at ``--tune-fraction`` of the budget; the configuration with the best median is
  then run on the ``--seeds`` test seeds (0 … S−1; tuning seeds are 1000+).  Every method
  sees the same starting points (uniform in the box, one per seed); annealing and CMA-ES
  draw their own populations from the seed.
* **Statistics**: median and interquartile mean (IQM) over test seeds with percentile
  bootstrap 95% intervals (2000 resamples).

Methods: the original's restart annealing, Metropolis chains, optimistix BFGS / NonlinearCG
/ GradientDescent (sigmoid reparametrisation), jaxopt L-BFGS-B / ProjectedGradient (box),
optax Adam — each gradient optimizer on the raw and on the smoothed objective (sample
average of a fixed antithetic pair, σ = a fraction of each box side; Adam draws fresh noise
and uses either estimator) — evosax CMA-ES and OpenAI-ES when evosax is installed, and a
hybrid (restart annealing, then BFGS from its best).

Diagnostics at the start (seed 0's starting point), midway (restart annealing's best after
half the budget, seed 0) and final (best controller found) controllers: gradient norm and
relative spread of the per-sample gradients within σ_d of the controller versus horizon
(¼ … 3 controller periods of continuous marching), dt (1, 2, 4 ms) and contact stiffness
(×½, ×2); the finite-time Lyapunov exponent from the growth of the state's tangent; cosine
agreement of the first-order and zeroth-order estimates of ∇F_σ (and of each with itself on
split samples); 1-D slices of the objective along random directions at scales 1e-9 … 1e-1
(float64), on the comparison objective and on the original's 15-s objective.

Outputs (``--out``): ``results.csv`` (one row per method), ``results.json`` (everything),
``learning_curves_steps.png``, ``learning_curves_wall.png``, ``gradient_variance_horizon.png``,
``chaos_slices.png``, ``estimator_cosine.png``, ``verdict.md`` and ``ledger.npz`` (every
evaluation: run id, kind, score, surrogate, controller, charged steps, wall time).  The
wall-clock curves are in machine-seconds per run: a batch of S starts' elapsed time / S
(jaxopt-lbfgsb runs its starts one after another, its own elapsed time); the rollouts'
compilation is excluded, each optimizer's own small program's is included.

``--quick`` runs the whole pipeline in minutes (2 seeds, 1 tuning seed, allowance 2, tiny
budgets, short diagnostics) and writes every file; its numbers mean little.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import pathlib
import platform
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]

FAMILIES = {
    "zeroth-order": "#1f77b4",
    "gradient": "#d62728",
    "smoothed gradient": "#ff7f0e",
    "hybrid": "#2ca02c",
}


# -- settings ---------------------------------------------------------------------------------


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


def settings_from_args(args) -> Settings:
    s = Settings(task=args.task)
    if args.quick:
        s = dataclasses.replace(
            s,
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
    for name in ("seeds", "tune_seeds", "allowance", "chunk", "population", "segments"):
        v = getattr(args, name.replace("-", "_"), None)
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


# -- statistics -----------------------------------------------------------------------------------


def iqm(x):
    import numpy as np

    x = np.sort(np.asarray(x, float))
    n = len(x)
    if n == 0:
        return float("nan")
    lo, hi = int(math.floor(0.25 * n)), int(math.ceil(0.75 * n))
    mid = x[lo:hi] if hi > lo else x
    return float(np.mean(mid))


def bootstrap_ci(x, stat, n_boot=2000, seed=0, level=0.95):
    import numpy as np

    x = np.asarray(x, float)
    if len(x) < 2:
        v = stat(x) if len(x) else float("nan")
        return float(v), float(v)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(x), size=(n_boot, len(x)))
    vals = np.array([stat(x[i]) for i in idx])
    a = (1 - level) / 2
    return float(np.quantile(vals, a)), float(np.quantile(vals, 1 - a))


# -- methods ------------------------------------------------------------------------------------


@dataclasses.dataclass
class Method:
    name: str
    family: str
    grid: list
    run: object  # (ctx, hp, x0, keys, budget, rid) -> Result
    note: str = ""


def build_methods(ctx):
    import jax

    from snakejax import anneal, optimize, smoothing

    s = ctx.settings
    P = ctx.problem
    K = s.population

    def scaled(problem, c):
        if c == 1:
            return problem
        base = problem.loss
        return optimize.Problem(
            loss=lambda x, a: c * base(x, a),
            lower=problem.lower,
            upper=problem.upper,
            cost=problem.cost,
            samples=problem.samples,
            mode=problem.mode,
        )

    def smooth(problem, sigma):
        """SAA smoothing with a fixed antithetic noise set per start, carried in args."""
        base = problem.loss
        n = s.smooth_samples
        scale = problem.upper - problem.lower

        def loss(x, a):
            rid, eps = a
            f = lambda y: base(problem.project(y), rid)  # noqa: E731
            return smoothing.smoothed(f, eps.astype(x.dtype), sigma, scale.astype(x.dtype))(x)

        return optimize.Problem(
            loss=loss, lower=problem.lower, upper=problem.upper, cost=problem.cost, samples=n, mode=problem.mode
        )

    def smooth_args(rid, keys):
        eps = jax.vmap(
            lambda k: smoothing.perturbations(jax.random.fold_in(k, 7), s.smooth_samples, P.dim, dtype=P.lower.dtype)
        )(keys)
        return (rid, eps)

    def ann(strategy):
        def run(ctx, hp, x0, keys, budget, rid):
            cfg = anneal.AnnealConfig(
                population=K,
                neighbour_scale=hp["neighbour_scale"],
                cooling=hp.get("cooling", 0.99),
                temperature0=hp.get("temperature0", 0.05),
                temperature_cooling=hp.get("temperature_cooling", 0.97),
            )
            return optimize.annealing(P, keys, budget, strategy, args=rid, config=cfg)

        return run

    def es(strategy):
        def run(ctx, hp, x0, keys, budget, rid):
            return optimize.evosax_es(
                P,
                x0,
                budget,
                strategy,
                key=keys[0],
                args=rid,
                population=K,
                std_init=hp["std_init"],
                learning_rate=hp.get("learning_rate", 0.05),
            )

        return run

    def optx(solver, smoothed):
        def run(ctx, hp, x0, keys, budget, rid):
            prob = scaled(P, hp.get("loss_scale", 1.0))
            args = rid
            if smoothed:
                prob, args = smooth(prob, hp["sigma"]), smooth_args(rid, keys)
            return optimize.optimistix_minimise(
                prob, x0, budget, solver, args=args, learning_rate=hp.get("learning_rate", 1.0)
            )

        return run

    def lbfgsb(smoothed):
        def run(ctx, hp, x0, keys, budget, rid):
            prob = scaled(P, hp.get("loss_scale", 1.0))
            args = rid
            if smoothed:
                prob, args = smooth(prob, hp["sigma"]), smooth_args(rid, keys)
            mark = ctx.ledger.mark()
            ids = list(map(int, rid))
            return optimize.jaxopt_lbfgsb(
                prob, x0, budget, args=args, vmap_starts=False, spent=lambda: ctx.ledger.charged(ids, mark)
            )

        return run

    def pg(smoothed):
        def run(ctx, hp, x0, keys, budget, rid):
            prob, args = P, rid
            if smoothed:
                prob, args = smooth(prob, hp["sigma"]), smooth_args(rid, keys)
            return optimize.jaxopt_projected_gradient(prob, x0, budget, args=args, stepsize=hp["stepsize"])

        return run

    def adam(estimator, smoothed_saa=False):
        def run(ctx, hp, x0, keys, budget, rid):
            if smoothed_saa:
                prob, args = smooth(P, hp["sigma"]), smooth_args(rid, keys)
                return optimize.optax_adam(prob, x0, budget, args=args, learning_rate=hp["learning_rate"])
            n = s.zo_samples if estimator == "zeroth_order" else s.fo_samples
            return optimize.optax_adam(
                P,
                x0,
                budget,
                key=keys[0],
                args=rid,
                learning_rate=hp["learning_rate"],
                estimator=estimator,
                sigma=hp.get("sigma", 0.02),
                n_samples=n,
            )

        return run

    def hybrid(ctx, hp, x0, keys, budget, rid):
        cfg = anneal.AnnealConfig(population=K, neighbour_scale=hp["neighbour_scale"], cooling=hp["cooling"])
        c = hp["loss_scale"]
        polish = lambda p, x, b, args=None: optimize.optimistix_minimise(scaled(p, c), x, b, "bfgs", args=args)  # noqa: E731
        return optimize.anneal_then_polish(
            P, keys, budget, fraction=hp["fraction"], config=cfg, polish=polish, args=rid
        )

    m = [
        Method(
            "anneal-restart",
            "zeroth-order",
            [
                dict(neighbour_scale=0.05, cooling=0.99),
                dict(neighbour_scale=0.05, cooling=0.9),
                dict(neighbour_scale=0.15, cooling=0.9),
            ],
            ann("restart"),
            "the original's algorithm, batched",
        ),
        Method(
            "anneal-metropolis",
            "zeroth-order",
            [
                dict(neighbour_scale=0.05, temperature0=0.05),
                dict(neighbour_scale=0.05, temperature0=0.01),
                dict(neighbour_scale=0.15, temperature0=0.01),
            ],
            ann("metropolis"),
        ),
    ]
    if optimize.evosax_available():
        m += [
            Method(
                "evosax-cma-es",
                "zeroth-order",
                [dict(std_init=0.2), dict(std_init=0.1), dict(std_init=0.3)],
                es("cma_es"),
            ),
            Method(
                "evosax-open-es",
                "zeroth-order",
                [
                    dict(std_init=0.1, learning_rate=0.05),
                    dict(std_init=0.05, learning_rate=0.02),
                    dict(std_init=0.2, learning_rate=0.1),
                ],
                es("open_es"),
            ),
        ]
    scales = [dict(loss_scale=10.0), dict(loss_scale=1.0), dict(loss_scale=100.0)]
    sm_scales = [
        dict(loss_scale=10.0, sigma=0.02),
        dict(loss_scale=10.0, sigma=0.05),
        dict(loss_scale=100.0, sigma=0.02),
    ]
    m += [
        Method("optimistix-bfgs", "gradient", scales, optx("bfgs", False)),
        Method("optimistix-ncg", "gradient", scales, optx("ncg", False)),
        Method(
            "optimistix-gd",
            "gradient",
            [dict(learning_rate=10.0), dict(learning_rate=1.0), dict(learning_rate=100.0)],
            optx("gd", False),
        ),
        Method(
            "jaxopt-lbfgsb",
            "gradient",
            scales,
            lbfgsb(False),
            "starts run one after another (see optimize.jaxopt_lbfgsb)",
        ),
        Method("jaxopt-pg", "gradient", [dict(stepsize=1.0), dict(stepsize=0.1), dict(stepsize=10.0)], pg(False)),
        Method(
            "optax-adam",
            "gradient",
            [dict(learning_rate=0.03), dict(learning_rate=0.01), dict(learning_rate=0.1)],
            adam(None),
        ),
        Method("optimistix-bfgs-smoothed", "smoothed gradient", sm_scales, optx("bfgs", True)),
        Method("optimistix-ncg-smoothed", "smoothed gradient", sm_scales, optx("ncg", True)),
        Method(
            "optimistix-gd-smoothed",
            "smoothed gradient",
            [
                dict(learning_rate=10.0, sigma=0.02),
                dict(learning_rate=10.0, sigma=0.05),
                dict(learning_rate=100.0, sigma=0.02),
            ],
            optx("gd", True),
        ),
        Method("jaxopt-lbfgsb-smoothed", "smoothed gradient", sm_scales, lbfgsb(True)),
        Method(
            "jaxopt-pg-smoothed",
            "smoothed gradient",
            [dict(stepsize=1.0, sigma=0.02), dict(stepsize=1.0, sigma=0.05), dict(stepsize=10.0, sigma=0.02)],
            pg(True),
        ),
        Method(
            "optax-adam-smoothed",
            "smoothed gradient",
            [
                dict(learning_rate=0.03, sigma=0.02),
                dict(learning_rate=0.03, sigma=0.05),
                dict(learning_rate=0.1, sigma=0.02),
            ],
            adam(None, smoothed_saa=True),
        ),
        Method(
            "optax-adam-first-order",
            "smoothed gradient",
            [
                dict(learning_rate=0.03, sigma=0.02),
                dict(learning_rate=0.03, sigma=0.05),
                dict(learning_rate=0.1, sigma=0.02),
            ],
            adam("first_order"),
            "fresh noise every step",
        ),
        Method(
            "optax-adam-zeroth-order",
            "zeroth-order",
            [
                dict(learning_rate=0.03, sigma=0.05),
                dict(learning_rate=0.03, sigma=0.02),
                dict(learning_rate=0.1, sigma=0.05),
            ],
            adam("zeroth_order"),
            "Gaussian (ES) gradient estimator",
        ),
        Method(
            "hybrid-anneal-bfgs",
            "hybrid",
            [
                dict(fraction=0.5, neighbour_scale=0.05, cooling=0.9, loss_scale=10.0),
                dict(fraction=0.75, neighbour_scale=0.05, cooling=0.9, loss_scale=10.0),
                dict(fraction=0.5, neighbour_scale=0.05, cooling=0.9, loss_scale=100.0),
            ],
            hybrid,
        ),
    ]
    if s.methods:
        unknown = set(s.methods) - {x.name for x in m}
        if unknown:
            raise SystemExit(f"unknown --methods {sorted(unknown)}; choose from {[x.name for x in m]}")
        m = [x for x in m if x.name in s.methods]
    for x in m:
        x.grid = x.grid[: s.allowance]
    return m


# -- context and runs ------------------------------------------------------------------------------


class Context:
    def __init__(self, settings: Settings):
        import jax.numpy as jnp

        import snakejax as sj
        from snakejax.search.ledger import Ledger
        from snakejax.task.objective import horizon_steps

        self.settings = settings
        self.spec = sj.WormSpec(n_segments=settings.segments, n_muscles=min(3, settings.segments - 1))
        self.layout = sj.ControllerLayout(n_muscles=self.spec.n_muscles)
        self.config = settings.objective()
        self.dtype = jnp.dtype(settings.dtype)
        self.system = sj.make_system(self.spec, dtype=self.dtype)
        self.n_steps = horizon_steps(self.config, settings.dt)
        self.ledger = Ledger(self.system, settings.dt, self.n_steps, self.layout, self.config, chunk=settings.chunk)
        self.problem = None

    def prepare(self, log):
        t0 = time.perf_counter()
        self.compile_seconds = self.ledger.warm_up()
        log(f"compiled the rollout programs in {self.compile_seconds:.1f} s")
        self.gradient_factor = self.ledger.measure_gradient_factor(repeats=5 if not self.settings.quick else 2)
        log(
            f"measured: one chunk of {self.settings.chunk} values {self.ledger.value_seconds:.3f} s, "
            f"value-and-gradients {self.ledger.gradient_seconds:.3f} s → a gradient costs "
            f"{self.gradient_factor:.2f} forward passes"
        )
        self.measured_gradient_factor = self.gradient_factor
        if self.settings.gradient_factor is not None:  # fixed for exact reproduction
            self.gradient_factor = self.ledger.gradient_factor = float(self.settings.gradient_factor)
            log(f"charging a gradient at the given --gradient-factor {self.gradient_factor:g} instead")
        self.problem = self.ledger.problem()
        self.prepare_seconds = time.perf_counter() - t0

    def starts(self, seeds):
        import jax
        import jax.numpy as jnp

        return jnp.stack([self.layout.sample(jax.random.PRNGKey(int(s)), dtype=self.dtype) for s in seeds])

    def keys(self, seeds):
        import jax
        import jax.numpy as jnp

        return jnp.stack([jax.random.fold_in(jax.random.PRNGKey(int(s)), 1) for s in seeds])


def run_once(ctx, method, hp, seeds, budget_steps, rid_base):
    import jax.numpy as jnp
    import numpy as np

    x0 = ctx.starts(seeds)
    keys = ctx.keys(seeds)
    rid = jnp.asarray(rid_base + np.arange(len(seeds)), jnp.int32)
    mark = ctx.ledger.mark()
    t_origin = ctx.ledger.now()
    t0 = time.perf_counter()
    result = method.run(ctx, hp, x0, keys, budget_steps, rid)
    wall = time.perf_counter() - t0
    stop = ctx.ledger.mark()
    return dict(result=result, mark=mark, stop=stop, rids=np.asarray(rid), t_origin=t_origin, wall=wall)


# -- diagnostics ---------------------------------------------------------------------------------


def horizon_diagnostics(ctx, stages, log):
    """Gradient norm / spread vs horizon, dt and stiffness; FTLE (tangent growth)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import snakejax as sj
    from snakejax import chaos

    s = ctx.settings
    lo, hi = ctx.layout.bounds()
    rng = np.random.default_rng(1)
    k_default = float(sj.ContactParams().stiffness)
    cases = []  # (label, stage, theta rows, dt, stiffness factor)
    for name, th in stages.items():
        cases.append((name, name, th, ctx.settings.dt, 1.0))
    final = stages["final"]
    for dt in s.diag_dts:
        if dt != ctx.settings.dt:
            cases.append((f"dt={dt * 1e3:g} ms", "final", final, dt, 1.0))
    for kf in s.diag_stiffness:
        if kf != 1.0:
            cases.append((f"k×{kf:g}", "final", final, ctx.settings.dt, kf))
    rows_theta, rows_dt, rows_k, rows_case = [], [], [], []
    for ci, (_, _, th, dt, kf) in enumerate(cases):
        pert = th[None] + s.diag_sigma * (hi - lo) * rng.standard_normal((s.diag_samples, len(th)))
        pert[0] = th
        pert = np.clip(pert, lo, hi)
        rows_theta.append(pert)
        rows_dt += [dt] * s.diag_samples
        rows_k += [kf * k_default] * s.diag_samples
        rows_case += [ci] * s.diag_samples
    thetas = np.concatenate(rows_theta)
    period_max = float(thetas[:, -1].max())
    record_every = 5
    dt_min = min(rows_dt)
    n_steps = int(math.ceil(s.diag_periods * period_max / dt_min / record_every)) * record_every
    dirs = chaos.random_directions(jax.random.PRNGKey(2), s.diag_directions, ctx.layout.n_params, dtype=ctx.dtype)
    spec = ctx.spec

    def one(th, dt, k):
        system = sj.make_system(spec, contact=sj.ContactParams(stiffness=k), dtype=ctx.dtype)
        return chaos.tangent_records(system, th, dirs, dt, n_steps, record_every, ctx.layout)

    fn = jax.jit(jax.vmap(one))
    t0 = time.perf_counter()
    recs = []
    B = len(thetas)
    step = max(1, ctx.settings.chunk)
    for i in range(0, B, step):
        sl = slice(i, min(B, i + step))
        r = fn(
            jnp.asarray(thetas[sl], ctx.dtype), jnp.asarray(rows_dt[sl], ctx.dtype), jnp.asarray(rows_k[sl], ctx.dtype)
        )
        recs.append(jax.device_get(r))
    tr = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *recs)
    log(
        f"tangent sweep: {B} rollouts of {n_steps} steps × {s.diag_directions} directions in {time.perf_counter() - t0:.1f} s"
    )
    fractions = np.arange(1, int(round(4 * s.diag_periods)) + 1) / 4.0
    P = ctx.layout.n_params
    out = []
    for ci, (label, stage, th, dt, kf) in enumerate(cases):
        idx = np.where(np.asarray(rows_case) == ci)[0]
        T = float(th[-1])
        times = tr.time[idx[0]]
        entry = dict(
            label=label,
            stage=stage,
            dt=dt,
            stiffness_factor=kf,
            period=T,
            fractions=fractions.tolist(),
            blew_up=int(np.sum(tr.blew_up[idx])),
        )
        gnorm, relstd, gnorm_center = [], [], []
        for fr in fractions:
            h = fr * T
            j = int(np.clip(np.searchsorted(times, h - 1e-9), 0, len(times) - 1))
            dv = tr.dx[idx][:, :, j] / times[j]  # (n, K): directional derivatives of mean speed
            ok = ~tr.blew_up[idx]
            dv = dv[ok] if ok.any() else dv
            norms = chaos.gradient_norm_estimate(dv, P)
            gnorm.append(float(np.median(norms)))
            gnorm_center.append(float(chaos.gradient_norm_estimate(dv[:1], P)[0]))
            mean = dv.mean(0)
            spread = np.sqrt(np.sum(dv.var(0, ddof=1))) if len(dv) > 1 else float("nan")
            relstd.append(float(spread / max(np.linalg.norm(mean), 1e-30)))
        ftle = [chaos.lyapunov_fit(times, tr.state_norm[i], t_min=0.5 * T, t_max=s.diag_periods * T) for i in idx]
        entry.update(
            gradient_norm=gnorm,
            gradient_norm_center=gnorm_center,
            relative_std=relstd,
            ftle_median=float(np.nanmedian(ftle)),
            ftle=[float(v) for v in ftle],
            log_tangent_t=times[: int(np.searchsorted(times, s.diag_periods * T)) + 1][::4].tolist(),
            log_tangent=np.nanmean(np.log(np.maximum(tr.state_norm[idx[0]], 1e-300)), axis=0)[
                : int(np.searchsorted(times, s.diag_periods * T)) + 1
            ][::4].tolist(),
        )
        out.append(entry)
    return dict(
        cases=out,
        sigma=s.diag_sigma,
        samples=s.diag_samples,
        directions=s.diag_directions,
        record_every=record_every,
        n_steps=n_steps,
    )


def cosine_diagnostics(ctx, stages, log):
    """First- vs zeroth-order estimates of ∇F_σ at the stage controllers (ledger run id −1)."""
    import numpy as np

    from snakejax import smoothing

    s = ctx.settings
    lo, hi = ctx.layout.bounds()
    w = hi - lo
    rng = np.random.default_rng(3)
    out = []
    t0 = time.perf_counter()
    for name, th in stages.items():
        for sigma in s.cosine_sigmas:
            nf, nz = s.cosine_fo, s.cosine_zo
            ef = rng.standard_normal((nf // 2, len(th)))
            ef = np.concatenate([ef, -ef])
            pts = th + sigma * w * ef
            inside = (pts > lo) & (pts < hi)
            _, _, g = ctx.ledger.evaluate(np.clip(pts, lo, hi), -1, gradient=True)
            g = g * inside  # chain rule through the clip onto the box
            ez = rng.standard_normal((nz // 2, len(th)))
            ez = np.concatenate([ez, -ez])
            sur, _ = ctx.ledger.evaluate(np.clip(th + sigma * w * ez, lo, hi), -1)
            h = nz // 2
            zterms = ((sur[:h] - sur[h:]) / 2.0)[:, None] * ez[:h] / (sigma * w)
            fo, zo = g.mean(0), zterms.mean(0)
            cos = lambda a, b: float(np.asarray(smoothing.cosine(a, b)))  # noqa: E731
            half_f, half_z = max(1, nf // 2), max(1, h // 2)
            # split halves keep antithetic pairs together for FO (rows i and i + nf/2)
            fa = np.concatenate([g[: nf // 4 or 1], g[nf // 2 : nf // 2 + (nf // 4 or 1)]]).mean(0)
            fb = np.concatenate([g[nf // 4 or 1 : nf // 2], g[nf // 2 + (nf // 4 or 1) :]]).mean(0) if nf >= 4 else fa
            za, zb = zterms[:half_z].mean(0), zterms[half_z:].mean(0) if h > 1 else zterms[:1].mean(0)
            out.append(
                dict(
                    stage=name,
                    sigma=sigma,
                    cos_fo_zo=cos(fo, zo),
                    cos_fo_halves=cos(fa, fb) if nf >= 4 else float("nan"),
                    cos_zo_halves=cos(za, zb) if h > 1 else float("nan"),
                    fo_norm=float(np.linalg.norm(fo)),
                    zo_norm=float(np.linalg.norm(zo)),
                    fo_relative_std=float(np.sqrt(np.sum(g.var(0, ddof=1)) / nf) / max(np.linalg.norm(fo), 1e-30)),
                    zo_relative_std=float(np.sqrt(np.sum(zterms.var(0, ddof=1)) / h) / max(np.linalg.norm(zo), 1e-30))
                    if h > 1
                    else float("nan"),
                    fo_cost_forward_passes=nf * ctx.gradient_factor,
                    zo_cost_forward_passes=nz,
                )
            )
            del half_f
    log(f"estimator cosines in {time.perf_counter() - t0:.1f} s")
    return out


def original_objective(quick: bool):
    """The original's objective (hard switching, constant-torque pause, 3 cycles of 3 s + at
    most 2 s), or with ``quick`` one cycle of 1 s + 0.5 s of the original's gait."""
    from snakejax.control.gait import GaitConfig
    from snakejax.task.objective import ObjectiveConfig

    if quick:
        return "the original's gait, 1 cycle of 1 s + 0.5 s", ObjectiveConfig(GaitConfig(march_time=1.0, max_pause=0.5), 1)
    return "the original's objective (3 cycles, 15 s)", ObjectiveConfig()


def transfer_scores(per_seed, spec, layout, quick, dt, log):
    """Score every run's best controller on the original's objective (does the short-horizon
    optimum transfer?).  Adds ``original_score`` to each ``per_seed`` entry; returns the label."""
    import numpy as np

    from snakejax.task.evaluate import evaluate

    label, cfg = original_objective(quick)
    names = [m for m in per_seed if len(per_seed[m]["best_theta"])]
    thetas = np.concatenate([np.asarray(per_seed[m]["best_theta"], float) for m in names])
    ok = np.all(np.isfinite(thetas), axis=1)
    lo, hi = layout.bounds()
    t0 = time.perf_counter()
    out = evaluate(np.clip(np.where(ok[:, None], thetas, 0.5), lo, hi), spec=spec, layout=layout, config=cfg, dt=dt,
                   dtype="float32")
    scores = np.where(ok, np.asarray(out.score, float), np.nan)
    i = 0
    for m in names:
        n = len(per_seed[m]["best_theta"])
        per_seed[m]["original_score"] = scores[i : i + n].tolist()
        i += n
    log(f"scored {len(thetas)} best controllers on {label} in {time.perf_counter() - t0:.1f} s")
    return label


def add_transfer_columns(rows, per_seed):
    import numpy as np

    for r in rows:
        v = np.asarray(per_seed.get(r["method"], {}).get("original_score", []), float)
        v = v[np.isfinite(v)]
        r["original_score_median"] = float(np.median(v)) if len(v) else float("nan")
        r["original_score_iqm"] = iqm(v) if len(v) else float("nan")
        lo, hi = bootstrap_ci(v, iqm) if len(v) else (float("nan"), float("nan"))
        r["original_score_iqm_ci_low"], r["original_score_iqm_ci_high"] = lo, hi


def write_csv(out, rows):
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def slice_diagnostics(ctx, theta, log):
    """1-D slices of the objective along random directions, float64."""
    import numpy as np

    from snakejax import chaos
    from snakejax.control.gait import GaitConfig
    from snakejax.task.evaluate import evaluate
    from snakejax.task.objective import ObjectiveConfig

    s = ctx.settings
    rng = np.random.default_rng(4)
    dirs = rng.standard_normal((s.slice_directions, len(theta)))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    objectives = [("comparison objective (%s)" % ctx.settings.task, ctx.config, "score")]
    if s.original_full:
        objectives.append(("the original's objective (3 cycles, 15 s)", ObjectiveConfig(), "score"))
    else:
        objectives.append(
            (
                "the original's gait, 1 cycle of 1 s + 0.5 s",
                ObjectiveConfig(GaitConfig(march_time=1.0, max_pause=0.5), 1),
                "score",
            )
        )
    scales = np.asarray(s.slice_scales)
    out = []
    for label, cfg, field in objectives:
        t0 = time.perf_counter()
        offsets = np.concatenate([[0.0], scales, -scales])
        pts = chaos.slice_points(theta, dirs, offsets).reshape(-1, len(theta))
        dense_off = np.concatenate([np.linspace(-d, d, s.slice_dense_points) for d in s.slice_dense])
        dense = chaos.slice_points(theta, dirs[:1], dense_off).reshape(-1, len(theta))
        allpts = np.concatenate([pts, dense])
        res = evaluate(
            allpts,
            spec=ctx.spec,
            config=cfg,
            layout=ctx.layout,
            dt=ctx.settings.dt,
            dtype="float64",
            validate=False,
            chunk_size=max(2, ctx.settings.chunk),
        )
        v = np.asarray(getattr(res, field), float)
        n1 = len(pts)
        vals = v[:n1].reshape(len(dirs), len(offsets))
        center = vals[:, 0]
        diffs = np.abs(vals[:, 1:] - center[:, None])  # (D, 2·len(scales))
        ns = len(scales)
        d_abs = np.maximum(diffs[:, :ns], diffs[:, ns:])  # worst of ± at each scale
        dense_vals = v[n1:].reshape(len(s.slice_dense), s.slice_dense_points)
        out.append(
            dict(
                label=label,
                field=field,
                center=center.tolist(),
                scales=scales.tolist(),
                abs_change=d_abs.tolist(),
                dense_scales=list(s.slice_dense),
                dense_offsets=[np.linspace(-d, d, s.slice_dense_points).tolist() for d in s.slice_dense],
                dense_values=dense_vals.tolist(),
                seconds=time.perf_counter() - t0,
                fell=int(np.sum(np.asarray(res.fell))),
                blew_up=int(np.sum(np.asarray(res.blew_up))),
            )
        )
        log(f"slices of {label}: {len(allpts)} float64 rollouts in {time.perf_counter() - t0:.1f} s")
    return out


# -- figures ----------------------------------------------------------------------------------------


def _band(ax, x, Y, color, label, ls="-"):
    import numpy as np

    with np.errstate(all="ignore"):
        med = np.nanmedian(Y, 0)
        q1, q3 = np.nanpercentile(Y, 25, 0), np.nanpercentile(Y, 75, 0)
    ax.plot(x, med, color=color, label=label, ls=ls, lw=1.4)
    ax.fill_between(x, q1, q3, color=color, alpha=0.12, lw=0)


def figure_curves(rows, curves, out, xkey, xlabel, fname):
    import matplotlib.pyplot as plt
    import numpy as np

    fams = list(FAMILIES)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8), sharey=True)
    styles = ["-", "--", ":", "-."]
    groups = [("zeroth-order", "hybrid"), ("gradient", "smoothed gradient")]
    for ax, grp in zip(axes, groups, strict=True):
        k = {f: 0 for f in fams}
        for r in rows:
            if r["family"] not in grp:
                continue
            c = curves[r["method"]]
            x = np.asarray(c[xkey + "_grid"])
            Y = np.asarray(c[xkey], float)
            _band(ax, x, Y, FAMILIES[r["family"]], r["method"], styles[k[r["family"]] % 4])
            k[r["family"]] += 1
        ax.set_xlabel(xlabel)
        ax.set_title(" / ".join(grp))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    axes[0].set_ylabel("best score so far (length/s), median and IQR over seeds")
    fig.tight_layout()
    fig.savefig(out / fname, dpi=110)
    plt.close(fig)


def figure_variance(diag, out):
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 4, figsize=(17, 4.2))
    stage_cases = [c for c in diag["cases"] if c["label"] == c["stage"]]
    other = [c for c in diag["cases"] if c["label"] != c["stage"]]
    base_final = [c for c in stage_cases if c["stage"] == "final"]
    for c in stage_cases:
        fr = np.asarray(c["fractions"])
        axes[0].semilogy(fr, c["gradient_norm"], "o-", ms=3, label=f"{c['stage']} (T={c['period']:.2f} s)")
        axes[1].semilogy(fr, c["relative_std"], "o-", ms=3, label=c["stage"])
    for c in base_final + other:
        fr = np.asarray(c["fractions"])
        axes[2].semilogy(
            fr,
            c["gradient_norm"],
            "o-",
            ms=3,
            label=f"final, {c['label'] if c['label'] != 'final' else 'dt=2 ms, k×1'}",
        )
    for c in stage_cases:
        axes[3].plot(c["log_tangent_t"], c["log_tangent"], lw=1.2, label=f"{c['stage']}: λ≈{c['ftle_median']:.2f} /s")
    axes[0].set_title("‖∇ mean speed(h)‖ (median over σ-neighbourhood)")
    axes[1].set_title(f"spread of ∇ within σ={diag['sigma']:g} / ‖mean ∇‖")
    axes[1].axhline(1.0, color="k", lw=0.8, ls="--")
    axes[2].set_title("final controller: dt and contact stiffness")
    axes[3].set_title("log ‖state tangent‖ while marching (FTLE)")
    for ax in axes[:3]:
        ax.set_xlabel("horizon h / controller period T")
    axes[3].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "gradient_variance_horizon.png", dpi=110)
    plt.close(fig)


def figure_slices(slices, out):
    import matplotlib.pyplot as plt
    import numpy as np

    n = len(slices)
    nd = len(slices[0]["dense_scales"])
    fig, axes = plt.subplots(n, 1 + nd, figsize=(4.2 * (1 + nd), 3.6 * n), squeeze=False)
    for i, sl in enumerate(slices):
        ax = axes[i, 0]
        sc = np.asarray(sl["scales"])
        for d, ch in enumerate(sl["abs_change"]):
            ax.loglog(sc, np.maximum(ch, 1e-17), "o-", ms=3, label=f"direction {d}")
        ax.loglog(
            sc, sc * np.nanmax(np.asarray(sl["abs_change"])[:, -1]) / sc[-1], "k:", lw=0.8, label="∝ scale (smooth)"
        )
        ax.set_xlabel("perturbation size along a unit direction")
        ax.set_ylabel("|Δ score| (length/s)")
        ax.set_title(sl["label"], fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        for j, (dsc, off, vals) in enumerate(zip(sl["dense_scales"], sl["dense_offsets"], sl["dense_values"], strict=True)):
            a = axes[i, 1 + j]
            a.plot(np.asarray(off) / dsc, vals, ".-", ms=3)
            a.set_xlabel(f"offset / {dsc:g}")
            a.set_title(f"slice at scale {dsc:g}", fontsize=9)
            a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "chaos_slices.png", dpi=110)
    plt.close(fig)


def figure_cosine(cos, out):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    stages = sorted({c["stage"] for c in cos}, key=["start", "mid", "final"].index)
    for st in stages:
        cs = [c for c in cos if c["stage"] == st]
        sig = [c["sigma"] for c in cs]
        axes[0].semilogx(sig, [c["cos_fo_zo"] for c in cs], "o-", label=f"{st}: FO vs ZO")
        axes[0].semilogx(sig, [c["cos_zo_halves"] for c in cs], "x:", label=f"{st}: ZO half vs half")
        axes[0].semilogx(sig, [c["cos_fo_halves"] for c in cs], "+--", label=f"{st}: FO half vs half")
        axes[1].loglog(sig, [c["fo_relative_std"] for c in cs], "o-", label=f"{st}: first order")
        axes[1].loglog(sig, [c["zo_relative_std"] for c in cs], "x:", label=f"{st}: zeroth order")
    axes[0].set_title("cosine agreement of ∇F_σ estimates")
    axes[1].set_title("standard error / ‖estimate‖")
    for ax in axes:
        ax.set_xlabel("σ (fraction of each box side)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "estimator_cosine.png", dpi=110)
    plt.close(fig)


# -- verdict ------------------------------------------------------------------------------------


def write_verdict(out, summary):
    """verdict.md from a results.json summary (also used by ``--report-only``)."""
    import numpy as np

    rows, diag, cos, slices = summary["methods"], summary["horizon"], summary["estimator_cosine"], summary["slices"]
    st = dict(summary["settings"])
    for k, v in st.items():
        if isinstance(v, list):
            st[k] = tuple(v)
    settings = Settings(**st)
    gait = settings.objective().gait
    n_steps, cmd, seconds = summary["n_steps"], summary["command"], summary["seconds"]
    factor = summary["gradient_factor"]
    measured = summary.get("measured_gradient_factor", factor)
    ranked = sorted(rows, key=lambda r: -r["iqm"])
    best = ranked[0]
    by_fam = {}
    for r in ranked:
        by_fam.setdefault(r["family"], r)
    anneal = next((r for r in rows if r["method"] == "anneal-restart"), None)
    grad_best = by_fam.get("gradient")
    sgrad_best = by_fam.get("smoothed gradient")
    zo_best = by_fam.get("zeroth-order")
    hyb = by_fam.get("hybrid")

    def ci(r):
        return f"{r['iqm']:.3f} [{r['iqm_ci_low']:.3f}, {r['iqm_ci_high']:.3f}]"

    def cmp(a, b):
        if a is None or b is None:
            return "n/a"
        if a["iqm_ci_low"] > b["iqm_ci_high"]:
            return f"**{a['method']} beats {b['method']}** (IQM intervals do not overlap)"
        if b["iqm_ci_low"] > a["iqm_ci_high"]:
            return f"**{b['method']} beats {a['method']}** (IQM intervals do not overlap)"
        return f"{a['method']} and {b['method']} are not distinguishable at this budget (IQM intervals overlap)"

    lines = [
        "# Verdict: gradients vs annealing on the worm",
        "",
        f"Task: {settings.task} horizon ({gait.march_time:g}-s march + {gait.max_pause:g}-s pause, "
        f"1 cycle, {n_steps} steps at dt = {settings.dt:g} s, smooth PD gait, {settings.dtype}); "
        f"budget {settings.budget:g} rollouts = {settings.budget * n_steps:,.0f} simulated steps per run; "
        f"{settings.seeds} test seeds; allowance {settings.allowance} configurations × {settings.tune_seeds} tuning "
        f"seed(s) at {settings.tune_fraction:g} of the budget. A value-and-gradient was charged "
        f"{factor:.2f} forward passes (reverse mode, checkpointed, batch {settings.chunk}; measured here: "
        f"{measured:.2f}"
        + (", overridden by --gradient-factor)." if settings.gradient_factor is not None else ")."),
        "",
        f"Reproduce: `{cmd}` ({seconds / 60:.1f} min on {os.cpu_count()} CPU cores"
        f"{', quick mode: the numbers are a smoke test' if settings.quick else ''}).",
        "",
        "## Ranking (IQM of the best score within budget, bootstrap 95% interval, length/s)",
        "",
    ]
    for i, r in enumerate(ranked, 1):
        lines.append(f"{i}. {r['method']} ({r['family']}): {ci(r)}, median {r['median']:.3f}")
    lines += ["", "## What the data support", ""]
    lines.append(f"* Best overall: **{best['method']}** ({best['family']}), IQM {ci(best)}.")
    lines.append(f"* The original's annealing vs the best raw-gradient method: {cmp(anneal, grad_best)}.")
    lines.append(f"* The original's annealing vs the best smoothed-gradient method: {cmp(anneal, sgrad_best)}.")
    lines.append(f"* Best zeroth-order vs best gradient-based: {cmp(zo_best, grad_best)}.")
    if hyb is not None:
        lines.append(f"* Hybrid (annealing → BFGS polish) vs annealing alone: {cmp(hyb, anneal)}.")
    if anneal is not None:
        wins = [r["method"] for r in rows if r is not anneal and anneal["iqm_ci_low"] > r["iqm_ci_high"]]
        losses = [r["method"] for r in rows if r is not anneal and r["iqm_ci_low"] > anneal["iqm_ci_high"]]
        ties = [r["method"] for r in rows if r is not anneal and r["method"] not in wins + losses]
        lines.append(f"* Where the original's annealing wins (IQM intervals apart): {', '.join(wins) or 'nowhere'}; "
                     f"where it loses: {', '.join(losses) or 'nowhere'}; indistinguishable: {', '.join(ties) or 'none'}.")
    if "original_score_iqm" in rows[0]:
        tr = sorted(rows, key=lambda r: -(r["original_score_iqm"] if math.isfinite(r["original_score_iqm"]) else -9))
        lines.append(
            f"* Transfer to {summary.get('transfer_objective', 'the original objective')} (each run's best controller "
            "re-scored there; IQM [95%]): " + ", ".join(
                f"{r['method']} {r['original_score_iqm']:.3f} [{r['original_score_iqm_ci_low']:.3f}, "
                f"{r['original_score_iqm_ci_high']:.3f}]" for r in tr)
            + ". The comparison objective is a short window, so its optimum need not be a good 15-s gait."
        )
    drift = [r for r in ranked if r["returned_score_median"] < r["median"] - 0.1]
    if drift:
        lines.append(
            "* Best *evaluated* is not best *returned*: the score at the solution the library returned (median) is "
            + ", ".join(f"{r['method']} {r['returned_score_median']:.3f} vs {r['median']:.3f}" for r in drift[:8])
            + ". These methods found their best controllers on the way (large or noisy steps) and moved off them; "
            "annealing, CMA-ES and the hybrid keep their best."
        )
    stage = {c["stage"]: c for c in diag["cases"] if c["label"] == c["stage"]}
    lines += ["", "## Where chaos defeats gradients", ""]
    if not diag["cases"]:
        lines.append("* (diagnostics not run: `--no-diagnostics`)")
    for st, c in stage.items():
        rel = np.asarray(c["relative_std"])
        fr = np.asarray(c["fractions"])
        cross = fr[np.argmax(rel > 1.0)] if np.any(rel > 1.0) else None
        g0, g1 = c["gradient_norm"][0], c["gradient_norm"][-1]
        lines.append(
            f"* {st} controller (T = {c['period']:.2f} s): FTLE ≈ {c['ftle_median']:.2f} /s; ‖∇ mean speed‖ grows "
            f"{g1 / max(g0, 1e-30):.3g}× from h = {fr[0]:g}T to {fr[-1]:g}T; the per-sample gradients within "
            f"σ = {diag['sigma']:g} of it disagree more than they agree (spread > ‖mean‖) "
            + (
                f"from h ≈ {cross:g}T ({cross * c['period']:.2f} s) on."
                if cross is not None
                else "nowhere up to the longest horizon tested."
            )
        )
    for c in diag["cases"]:
        if c["label"] != c["stage"]:
            lines.append(
                f"* final controller, {c['label']}: FTLE ≈ {c['ftle_median']:.2f} /s, ‖∇‖ at {c['fractions'][-1]:g}T "
                f"= {c['gradient_norm'][-1]:.3g}."
            )
    for sl in slices:
        ch = np.asarray(sl["abs_change"]).max(0)
        sc = np.asarray(sl["scales"])
        big = sc[np.argmax(ch > 1e-3)] if np.any(ch > 1e-3) else None
        lines.append(
            f"* Slices of {sl['label']}: |Δscore| at scale {sc[0]:g} is {ch[0]:.2g}, at {sc[-1]:g} it is {ch[-1]:.2g}"
            + (f"; a change above 1e-3 length/s already at a nudge of {big:g}." if big is not None else ".")
        )
    if cos:
        for st in ["start", "mid", "final"]:
            cs = [c for c in cos if c["stage"] == st]
            if cs:
                lines.append(
                    f"* {st}: cosine(first-order, zeroth-order) = "
                    + ", ".join(f"{c['cos_fo_zo']:.2f} at σ={c['sigma']:g}" for c in cs)
                    + f" (first-order standard error/‖estimate‖ {cs[0]['fo_relative_std']:.2f}→{cs[-1]['fo_relative_std']:.2f}, "
                    f"zeroth-order {cs[0]['zo_relative_std']:.2f}→{cs[-1]['zo_relative_std']:.2f})."
                )
    lines += [
        "",
        "Files: results.csv, results.json, learning_curves_steps.png, learning_curves_wall.png, "
        "gradient_variance_horizon.png, chaos_slices.png, estimator_cosine.png.",
        "",
    ]
    (out / "verdict.md").write_text("\n".join(lines))


# -- main ------------------------------------------------------------------------------------


def report_only(out: pathlib.Path, add_transfer: bool = False) -> int:
    """Figures and verdict from an existing ``results.json`` (optionally adding the transfer
    scores on the original's objective, which needs simulation)."""
    import matplotlib

    matplotlib.use("Agg")
    summary = json.loads((out / "results.json").read_text())
    rows, curves = summary["methods"], summary["curves"]
    if add_transfer:
        import jax

        import snakejax as sj

        jax.config.update("jax_enable_x64", True)
        st = summary["settings"]
        spec = sj.WormSpec(n_segments=st["segments"], n_muscles=min(3, st["segments"] - 1))
        layout = sj.ControllerLayout(n_muscles=spec.n_muscles)
        t0 = time.perf_counter()
        summary["transfer_objective"] = transfer_scores(
            summary["per_seed"], spec, layout, st["quick"], st["dt"],
            lambda m: print(f"[{time.perf_counter() - t0:7.1f} s] {m}", file=sys.stderr, flush=True))
        add_transfer_columns(rows, summary["per_seed"])
        write_csv(out, rows)
        (out / "results.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    figure_curves(rows, curves, out, "steps", "simulated steps charged", "learning_curves_steps.png")
    figure_curves(rows, curves, out, "time", "wall-clock per run (machine-seconds: a batch's elapsed time / its starts)",
                  "learning_curves_wall.png")
    if summary["horizon"]["cases"]:
        figure_variance(summary["horizon"], out)
        figure_slices(summary["slices"], out)
        figure_cosine(summary["estimator_cosine"], out)
    write_verdict(out, summary)
    print(f"re-drew {out}/ from results.json", file=sys.stderr)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/gradient_vs_annealing")
    p.add_argument("--quick", action="store_true", help="the whole pipeline in minutes (smoke test)")
    p.add_argument("--seeds", type=int, default=None, help="test seeds per method (default 10; quick 2)")
    p.add_argument("--tune-seeds", dest="tune_seeds", type=int, default=None)
    p.add_argument("--tune-fraction", dest="tune_fraction", type=float, default=None)
    p.add_argument("--allowance", type=int, default=None, help="hyperparameter configurations per method (default 3)")
    p.add_argument(
        "--budget", type=float, default=None, help="rollouts' worth of simulated steps per run (default 200)"
    )
    p.add_argument("--task", choices=["short", "long"], default="short")
    p.add_argument("--population", type=int, default=None)
    p.add_argument("--chunk", type=int, default=None, help="rollouts per compiled call")
    p.add_argument("--segments", type=int, default=None, help="worm segments (tests use a small worm)")
    p.add_argument("--methods", default=None, help="comma-separated subset of methods")
    p.add_argument("--gradient-factor", dest="gradient_factor", type=float, default=None,
                   help="charge a value-and-gradient at this many forward passes instead of the measured ratio "
                        "(the measurement varies with machine load; fix it to reproduce a run exactly)")
    p.add_argument("--no-diagnostics", dest="diagnostics", action="store_false")
    p.add_argument("--report-only", dest="report_only", action="store_true",
                   help="re-draw the figures and verdict.md from --out's results.json (no simulation)")
    p.add_argument("--add-transfer", dest="add_transfer", action="store_true",
                   help="with --report-only: (re)score the saved best controllers on the original's objective")
    args = p.parse_args(argv)
    if args.report_only:
        return report_only(pathlib.Path(args.out), add_transfer=args.add_transfer)
    settings = settings_from_args(args)

    import jax

    jax.config.update("jax_enable_x64", True)  # the slices need float64; the comparison runs in settings.dtype
    cache = os.environ.get("SNAKEJAX_JAX_CACHE")
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    import matplotlib

    matplotlib.use("Agg")
    import numpy as np

    sys.path.insert(0, str(ROOT))
    from snakejax import optimize

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t_start:7.1f} s] {msg}", file=sys.stderr, flush=True)

    ctx = Context(settings)
    ctx.prepare(log)
    methods = build_methods(ctx)
    budget = settings.budget * ctx.n_steps
    log(
        f"{len(methods)} methods, budget {budget:,.0f} steps per run, evosax {'available' if optimize.evosax_available() else 'missing'}"
    )
    grid = np.linspace(0, budget, 41)
    rows, curves, tuning, per_seed, errors = [], {}, {}, {}, {}
    test_seeds = list(range(settings.seeds))
    tune_seeds = [1000 + i for i in range(settings.tune_seeds)]
    for mi, m in enumerate(methods):
        # -- tuning ----------------------------------------------------------------
        chosen, table = 0, []
        if len(m.grid) > 1 and tune_seeds:
            for ci, hp in enumerate(m.grid):
                try:
                    r = run_once(
                        ctx, m, hp, tune_seeds, settings.tune_fraction * budget, mi * 100_000 + 10_000 + ci * 1000
                    )
                    c = ctx.ledger.curves(r["rids"], settings.tune_fraction * budget, grid, r["mark"], r["stop"])
                    med = float(np.nanmedian(c["best"]))
                except ValueError as e:  # the tuning budget does not pay for one iteration
                    med = float("nan")
                    log(f"  {m.name} config {ci} not tunable at this budget: {e}")
                table.append(dict(config=hp, median_best=med))
            meds = np.array([t["median_best"] for t in table])
            chosen = int(np.nanargmax(meds)) if np.any(np.isfinite(meds)) else 0
        tuning[m.name] = dict(table=table, chosen=chosen)
        hp = m.grid[chosen]
        # -- test -----------------------------------------------------------------
        try:
            r = run_once(ctx, m, hp, test_seeds, budget, mi * 100_000)
        except Exception as e:  # keep the pipeline going; the failure is reported
            log(f"{m.name} FAILED: {type(e).__name__}: {e}")
            errors[m.name] = f"{type(e).__name__}: {e}"
            continue
        res = r["result"]
        # Wall-clock as machine-seconds per run: a batch of S starts shares the machine (its
        # elapsed time / S); jaxopt-lbfgsb runs its starts one after another (own time).
        scale = 1.0 if "lbfgsb" in m.name else 1.0 / len(test_seeds)
        pre = ctx.ledger.curves(r["rids"], budget, grid, r["mark"], r["stop"], time_scale=scale)
        t_end = float(np.nanmax(pre["seconds"])) if np.any(np.isfinite(pre["seconds"])) else r["wall"] * scale
        tgrid = np.linspace(0, max(t_end, 1e-3), 41)
        c = ctx.ledger.curves(r["rids"], budget, grid, r["mark"], r["stop"], time_grid=tgrid, time_scale=scale)
        charged = ctx.ledger.charged(r["rids"], r["mark"], r["stop"])
        best = c["best"]
        ret_sur, ret_score = ctx.ledger.evaluate(np.asarray(res.params, np.float64), -2)
        med_lo, med_hi = bootstrap_ci(best, np.median)
        iq_lo, iq_hi = bootstrap_ci(best, iqm)
        row = dict(
            method=m.name,
            family=m.family,
            library_method=res.method,
            config=json.dumps(hp),
            seeds=len(test_seeds),
            budget_steps=budget,
            median=float(np.median(best)),
            median_ci_low=med_lo,
            median_ci_high=med_hi,
            iqm=iqm(best),
            iqm_ci_low=iq_lo,
            iqm_ci_high=iq_hi,
            mean=float(np.mean(best)),
            std=float(np.std(best)),
            min=float(np.min(best)),
            max=float(np.max(best)),
            returned_score_median=float(np.median(ret_score)),
            returned_surrogate_median=float(np.median(ret_sur)),
            steps_used_median=float(np.median(c["used"])),
            steps_charged_median=float(np.median(charged)),
            wrapper_steps_median=float(np.median(np.asarray(res.sim_steps))),
            n_gradients_median=float(np.median(np.asarray(res.n_gradients))),
            n_values_median=float(np.median(np.asarray(res.n_values))),
            iterations_median=float(np.median(np.asarray(res.iterations))),
            wall_seconds=r["wall"],
            wall_seconds_per_run_median=float(np.nanmedian(c["seconds"])),
            note=m.note,
        )
        rows.append(row)
        curves[m.name] = dict(
            steps_grid=grid.tolist(),
            steps=np.where(np.isfinite(c["steps"]), c["steps"], np.nan).tolist(),
            time_grid=tgrid.tolist(),
            time=np.where(np.isfinite(c["time"]), c["time"], np.nan).tolist(),
        )
        per_seed[m.name] = dict(
            best=best.tolist(),
            best_theta=c["best_theta"].tolist(),
            returned_score=ret_score.tolist(),
            returned_surrogate=ret_sur.tolist(),
            charged=charged.tolist(),
            wrapper_steps=np.asarray(res.sim_steps).tolist(),
        )
        log(
            f"{m.name:26s} IQM {row['iqm']:.3f} [{iq_lo:.3f}, {iq_hi:.3f}] median {row['median']:.3f}  "
            f"(config {chosen}: {hp}; {r['wall']:.1f} s)"
        )
    # -- stage controllers --------------------------------------------------------------
    all_best = [
        (b, np.asarray(th)) for m in per_seed.values() for b, th in zip(m["best"], m["best_theta"], strict=True) if np.isfinite(b)
    ]
    final = max(all_best, key=lambda t: t[0])[1]
    start = np.asarray(ctx.starts([0])[0], np.float64)
    mid = final
    if "anneal-restart" in per_seed:
        mi = [m.name for m in methods].index("anneal-restart")
        mark = 0
        c = ctx.ledger.curves([mi * 100_000], budget / 2, grid)
        if np.isfinite(c["best"][0]):
            mid = c["best_theta"][0]
        del mark
    stages = {
        "start": np.clip(start, *ctx.layout.bounds()),
        "mid": np.clip(mid, *ctx.layout.bounds()),
        "final": np.clip(final, *ctx.layout.bounds()),
    }
    diag, cos, slices = dict(cases=[], sigma=settings.diag_sigma), [], []
    if args.diagnostics:
        cos = cosine_diagnostics(ctx, stages, log)
        diag = horizon_diagnostics(ctx, stages, log)
        slices = slice_diagnostics(ctx, stages["final"], log)
    # -- outputs -----------------------------------------------------------------------------
    transfer_label = transfer_scores(per_seed, ctx.spec, ctx.layout, settings.quick, settings.dt, log)
    add_transfer_columns(rows, per_seed)
    write_csv(out, rows)
    seconds = time.perf_counter() - t_start
    cmd = "python experiments/gradient_vs_annealing.py " + " ".join(argv if argv is not None else sys.argv[1:])
    summary = dict(
        command=cmd.strip(),
        seconds=seconds,
        settings=dataclasses.asdict(settings),
        machine=dict(
            platform=platform.platform(), cpus=os.cpu_count(), backend=jax.default_backend(), jax=jax.__version__
        ),
        n_steps=ctx.n_steps,
        budget_steps=budget,
        compile_seconds=ctx.compile_seconds,
        gradient_factor=ctx.gradient_factor,
        measured_gradient_factor=ctx.measured_gradient_factor,
        value_chunk_seconds=ctx.ledger.value_seconds,
        gradient_chunk_seconds=ctx.ledger.gradient_seconds,
        evosax=optimize.evosax_available(),
        methods=rows,
        errors=errors,
        tuning=tuning,
        curves=curves,
        per_seed=per_seed,
        transfer_objective=transfer_label,
        stages={k: v.tolist() for k, v in stages.items()},
        horizon=diag,
        estimator_cosine=cos,
        slices=slices,
    )
    (out / "results.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    ctx.ledger.save(out / "ledger.npz")  # every evaluation, for re-analysis
    figure_curves(rows, curves, out, "steps", "simulated steps charged", "learning_curves_steps.png")
    figure_curves(
        rows, curves, out, "time", "wall-clock per run (machine-seconds: a batch's elapsed time / its starts)",
        "learning_curves_wall.png",
    )
    if args.diagnostics:
        figure_variance(diag, out)
        figure_slices(slices, out)
        figure_cosine(cos, out)
    write_verdict(out, summary)
    log(f"wrote {out}/ in {seconds:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
