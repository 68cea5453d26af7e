"""Tuning and test runs through one ledger, the stage controllers, the diagnostics.

:func:`run` is the whole study up to its summary (the content of ``results.json`` less the
command line, the run time and the provenance, which the entry point adds): for each method
of :mod:`gva.methods`, the configurations of its grid on the tuning seeds, the best one on
the test seeds, the row of statistics; then the start / mid / final controllers, the
diagnostics of :mod:`gva.diagnostics` and the transfer scores.  Every rollout goes through
one :class:`snakejax.search.ledger.Ledger` (compiled once; each chunk of candidates one
native batch of the engine) whose records give the learning curves, cut at the budget.

Run ids: method ``mi``'s test seed ``j`` is charged to ``mi·100000 + j``, configuration
``ci``'s tuning seed ``j`` to ``mi·100000 + 10000 + ci·1000 + j``; the diagnostics' ledger
evaluations to −1, the returned solutions' re-evaluation to −2.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time

from .diagnostics import cosine_diagnostics, horizon_diagnostics, slice_diagnostics, transfer_scores
from .methods import build_methods
from .report import add_transfer_columns, bootstrap_ci, iqm
from .settings import Settings

CURVE_POINTS = 41
"""Points of the learning curves' step and time grids."""


class Context:
    """The shared state of a study: model, objective, ledger and the ledger's problem."""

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
        """Compile the ledger's programs, measure (or fix) the gradient's cost, make the problem."""
        t0 = time.perf_counter()
        self.compile_seconds = self.ledger.warm_up()
        log(f"compiled the rollout programs ({self.ledger.engine} engine) in {self.compile_seconds:.1f} s")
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
        """One uniform starting point in the box per seed, (S, P)."""
        import jax
        import jax.numpy as jnp

        return jnp.stack([self.layout.sample(jax.random.PRNGKey(int(s)), dtype=self.dtype) for s in seeds])

    def keys(self, seeds):
        """One PRNG key per seed, (S,)."""
        import jax
        import jax.numpy as jnp

        return jnp.stack([jax.random.fold_in(jax.random.PRNGKey(int(s)), 1) for s in seeds])


def run_once(ctx, method, hp, seeds, budget_steps, rid_base):
    """One configuration on ``seeds`` (run ids ``rid_base + j``): the Result and where its
    records lie in the ledger."""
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


def tune(ctx, m, mi, tune_seeds, budget, grid, log):
    """Each configuration of ``m.grid`` on the tuning seeds at ``tune_fraction`` of the budget;
    returns the index of the best median and the table."""
    import numpy as np

    s = ctx.settings
    chosen, table = 0, []
    if len(m.grid) > 1 and tune_seeds:
        for ci, hp in enumerate(m.grid):
            try:
                r = run_once(ctx, m, hp, tune_seeds, s.tune_fraction * budget, mi * 100_000 + 10_000 + ci * 1000)
                c = ctx.ledger.curves(r["rids"], s.tune_fraction * budget, grid, r["mark"], r["stop"])
                med = float(np.nanmedian(c["best"]))
            except ValueError as e:  # the tuning budget does not pay for one iteration
                med = float("nan")
                log(f"  {m.name} config {ci} not tunable at this budget: {e}")
            table.append(dict(config=hp, median_best=med))
        meds = np.array([t["median_best"] for t in table])
        chosen = int(np.nanargmax(meds)) if np.any(np.isfinite(meds)) else 0
    return chosen, table


def summarise(ctx, m, hp, r, test_seeds, budget, grid):
    """The test run ``r`` (:func:`run_once` of the chosen configuration on the test seeds)
    as ``(row, curves, per_seed)``: statistics, learning curves and per-seed results."""
    import numpy as np

    res = r["result"]
    # Wall-clock as machine-seconds per run: a batch of S starts shares the machine (its
    # elapsed time / S); jaxopt-lbfgsb runs its starts one after another (own time).
    scale = 1.0 if m.library == "lbfgsb" else 1.0 / len(test_seeds)
    pre = ctx.ledger.curves(r["rids"], budget, grid, r["mark"], r["stop"], time_scale=scale)
    t_end = float(np.nanmax(pre["seconds"])) if np.any(np.isfinite(pre["seconds"])) else r["wall"] * scale
    tgrid = np.linspace(0, max(t_end, 1e-3), CURVE_POINTS)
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
    curves = dict(
        steps_grid=grid.tolist(),
        steps=np.where(np.isfinite(c["steps"]), c["steps"], np.nan).tolist(),
        time_grid=tgrid.tolist(),
        time=np.where(np.isfinite(c["time"]), c["time"], np.nan).tolist(),
    )
    per_seed = dict(
        best=best.tolist(),
        best_theta=c["best_theta"].tolist(),
        returned_score=ret_score.tolist(),
        returned_surrogate=ret_sur.tolist(),
        charged=charged.tolist(),
        wrapper_steps=np.asarray(res.sim_steps).tolist(),
    )
    return row, curves, per_seed


def stage_controllers(ctx, methods, per_seed, budget, grid):
    """``start`` (seed 0's starting point), ``mid`` (restart annealing's best after half the
    budget, seed 0; else the final one) and ``final`` (the best controller any run found)."""
    import numpy as np

    all_best = [(b, np.asarray(th)) for m in per_seed.values()
                for b, th in zip(m["best"], m["best_theta"], strict=True) if np.isfinite(b)]
    final = max(all_best, key=lambda t: t[0])[1]
    start = np.asarray(ctx.starts([0])[0], np.float64)
    mid = final
    if "anneal-restart" in per_seed:
        mi = [m.name for m in methods].index("anneal-restart")
        c = ctx.ledger.curves([mi * 100_000], budget / 2, grid)
        if np.isfinite(c["best"][0]):
            mid = c["best_theta"][0]
    lo, hi = ctx.layout.bounds()
    return {"start": np.clip(start, lo, hi), "mid": np.clip(mid, lo, hi), "final": np.clip(final, lo, hi)}


def run(settings: Settings, log, diagnostics: bool = True):
    """The whole study: returns ``(summary, ledger)``."""
    import jax
    import numpy as np

    from snakejax.search import optimize

    ctx = Context(settings)
    ctx.prepare(log)
    methods = build_methods(settings)
    budget = settings.budget * ctx.n_steps
    log(f"{len(methods)} methods, budget {budget:,.0f} steps per run, "
        f"evosax {'available' if optimize.evosax_available() else 'missing'}")
    grid = np.linspace(0, budget, CURVE_POINTS)
    rows, curves, tuning, per_seed, errors = [], {}, {}, {}, {}
    test_seeds = list(range(settings.seeds))
    tune_seeds = [1000 + i for i in range(settings.tune_seeds)]
    for mi, m in enumerate(methods):
        chosen, table = tune(ctx, m, mi, tune_seeds, budget, grid, log)
        tuning[m.name] = dict(table=table, chosen=chosen)
        hp = m.grid[chosen]
        try:
            r = run_once(ctx, m, hp, test_seeds, budget, mi * 100_000)
        except Exception as e:  # keep the pipeline going; the failure is reported
            log(f"{m.name} FAILED: {type(e).__name__}: {e}")
            errors[m.name] = f"{type(e).__name__}: {e}"
            continue
        row, curves[m.name], per_seed[m.name] = summarise(ctx, m, hp, r, test_seeds, budget, grid)
        rows.append(row)
        log(f"{m.name:26s} IQM {row['iqm']:.3f} [{row['iqm_ci_low']:.3f}, {row['iqm_ci_high']:.3f}] "
            f"median {row['median']:.3f}  (config {chosen}: {hp}; {r['wall']:.1f} s)")
    stages = stage_controllers(ctx, methods, per_seed, budget, grid)
    diag, cos, slices = dict(cases=[], sigma=settings.diag_sigma), [], []
    if diagnostics:
        cos = cosine_diagnostics(ctx, stages, log)
        diag = horizon_diagnostics(ctx, stages, log)
        slices = slice_diagnostics(ctx, stages["final"], log)
    transfer_label = transfer_scores(per_seed, ctx.spec, ctx.layout, settings.quick, settings.dt, log)
    add_transfer_columns(rows, per_seed)
    summary = dict(
        settings=dataclasses.asdict(settings),
        machine=dict(platform=platform.platform(), cpus=os.cpu_count(), backend=jax.default_backend(),
                     jax=jax.__version__),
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
    return summary, ctx.ledger
