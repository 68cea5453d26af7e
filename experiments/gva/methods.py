"""The method table: every compared method, its library method and its hyperparameter grid.

Each row names a method of :data:`snakejax.search.optimize.METHODS` (``library``) and what
the study adds to it: a loss scale (``loss_scale``), the SAA-smoothed objective with fixed
per-start noise (``smoothed``, σ = ``sigma``), or Adam's fresh-noise gradient estimator
(``estimator``).  :meth:`Method.run` builds the problem and calls

* :func:`snakejax.search.optimize.minimise` for the methods that start from the seeds'
  starting points and draw no noise (BFGS, NonlinearCG, gradient descent, L-BFGS-B,
  projected gradient, Adam on the raw or the SAA-smoothed loss);
* the same table entry directly (``fn, fixed = METHODS[name]``) for the methods that draw
  random numbers from the seeds: annealing and the hybrid take one PRNG key *per seed*,
  CMA-ES / OpenAI-ES and Adam's estimators the first seed's key.  ``minimise`` would split
  one key into the runs' keys instead, so a seed's run would depend on how many seeds run
  beside it, and the recorded results would change.

A configuration is a dict of hyperparameters; the grids' first ``--allowance`` entries are
tuned (the first entry is the default).
"""

from __future__ import annotations

import dataclasses

FAMILIES = {
    "zeroth-order": "#1f77b4",
    "gradient": "#d62728",
    "smoothed gradient": "#ff7f0e",
    "hybrid": "#2ca02c",
}
"""Method families and their colours in the figures."""

ANNEAL_OPTIONS = ("neighbour_scale", "cooling", "temperature0", "temperature_cooling")
"""Hyperparameters that go to :class:`snakejax.search.anneal.AnnealConfig`."""

KEYED = ("anneal-restart", "anneal-metropolis", "hybrid")
"""Library methods that draw their own starts, one PRNG key per seed."""

SEEDED = ("cma-es", "open-es")
"""Library methods that start from the seeds' points and draw noise from the first seed's key."""


@dataclasses.dataclass
class Method:
    """One row of the table.

    Attributes:
        name: the study's name (a row of ``results.csv``).
        family: a key of :data:`FAMILIES`.
        library: the key of :data:`snakejax.search.optimize.METHODS` it runs.
        grid: hyperparameter configurations, default first.
        smoothed: minimise the SAA-smoothed loss (fixed antithetic noise per start).
        estimator: Adam's fresh-noise estimator (``"first_order"`` / ``"zeroth_order"``).
        options: fixed keyword options of the library call.
        note: a remark for the table.
    """

    name: str
    family: str
    library: str
    grid: list
    smoothed: bool = False
    estimator: str | None = None
    options: dict = dataclasses.field(default_factory=dict)
    note: str = ""

    def run(self, ctx, hp, x0, keys, budget, rid):
        """Run the configuration ``hp`` from the starts ``x0`` (S, P) / the seeds' ``keys``
        (S,) on ``budget`` steps per run, charging run ids ``rid`` (S,) in the ledger."""
        from snakejax.search import optimize

        s, P, K = ctx.settings, ctx.problem, ctx.settings.population
        lib = self.library
        if lib in ("anneal-restart", "anneal-metropolis"):
            return table_call(lib, P, keys, budget, args=rid, config=anneal_config(K, hp))
        if lib == "hybrid":
            c = hp["loss_scale"]

            def polish(p, x, b, args=None):
                return optimize.minimise(scaled(p, c), "bfgs", b, x0=x, args=args)

            return table_call(lib, P, keys, budget, fraction=hp["fraction"], config=anneal_config(K, hp),
                              polish=polish, args=rid)
        if lib in SEEDED:
            return table_call(lib, P, x0, budget, key=keys[0], args=rid, population=K, std_init=hp["std_init"],
                              learning_rate=hp.get("learning_rate", 0.05))
        if self.estimator is not None:  # Adam, fresh noise every step
            n = s.zo_samples if self.estimator == "zeroth_order" else s.fo_samples
            return table_call(lib, P, x0, budget, key=keys[0], args=rid, learning_rate=hp["learning_rate"],
                              estimator=self.estimator, sigma=hp.get("sigma", 0.02), n_samples=n, **self.options)
        prob, args = scaled(P, hp.get("loss_scale", 1.0)), rid
        if self.smoothed:
            prob, args = smooth(prob, hp["sigma"], s.smooth_samples), smooth_args(ctx, rid, keys)
        opts = dict(self.options)
        if lib in ("bfgs", "ncg", "gd"):
            opts["learning_rate"] = hp.get("learning_rate", 1.0)
        elif lib == "projected-gradient":
            opts["stepsize"] = hp["stepsize"]
        elif lib == "adam":
            opts["learning_rate"] = hp["learning_rate"]
        elif lib == "lbfgsb":  # its starts run one after another; the ledger says what each has spent
            mark, ids = ctx.ledger.mark(), [int(r) for r in rid]
            opts["spent"] = lambda: ctx.ledger.charged(ids, mark)
        return optimize.minimise(prob, lib, budget, x0=x0, args=args, **opts)


# -- building blocks -------------------------------------------------------------------------


def table_call(library, problem, first, budget, **options):
    """``optimize.METHODS[library]`` called directly: ``fn(problem, first, budget, **fixed,
    **options)`` where ``first`` is the (S, P) starts or the (S,) per-seed keys."""
    from snakejax.search import optimize

    fn, fixed = optimize.METHODS[library]
    return fn(problem, first, budget, **{**fixed, **options})


def anneal_config(population, hp):
    """The :class:`~snakejax.search.anneal.AnnealConfig` of a configuration (its annealing
    keys; the rest keep AnnealConfig's defaults)."""
    from snakejax.search import anneal

    return anneal.AnnealConfig(population=population, **{k: hp[k] for k in ANNEAL_OPTIONS if k in hp})


def scaled(problem, c):
    """The problem with its loss multiplied by ``c`` (the problem itself for c = 1)."""
    from snakejax.search.problem import Problem

    if c == 1:
        return problem
    base = problem.loss
    return Problem(loss=lambda x, a: c * base(x, a), lower=problem.lower, upper=problem.upper, cost=problem.cost,
                   samples=problem.samples, mode=problem.mode)


def smooth(problem, sigma, n):
    """SAA smoothing with a fixed antithetic noise set per start, carried in args
    (``(run id, eps (n, P))``; see :func:`smooth_args`): n samples per call."""
    from snakejax.search import smoothing
    from snakejax.search.problem import Problem

    base = problem.loss
    scale = problem.upper - problem.lower

    def loss(x, a):
        rid, eps = a
        f = lambda y: base(problem.project(y), rid)  # noqa: E731
        return smoothing.smoothed(f, eps.astype(x.dtype), sigma, scale.astype(x.dtype))(x)

    return Problem(loss=loss, lower=problem.lower, upper=problem.upper, cost=problem.cost, samples=n,
                   mode=problem.mode)


def smooth_args(ctx, rid, keys):
    """Per-start args of :func:`smooth`: the run ids and each seed's fixed noise."""
    import jax

    from snakejax.search import smoothing

    n, P = ctx.settings.smooth_samples, ctx.problem
    eps = jax.vmap(lambda k: smoothing.perturbations(jax.random.fold_in(k, 7), n, P.dim, dtype=P.lower.dtype))(keys)
    return (rid, eps)


# -- the table ---------------------------------------------------------------------------------


def table(evosax: bool) -> list[Method]:
    """Every method, in the order of the tables (the evosax rows only when it is installed)."""
    m = [
        Method("anneal-restart", "zeroth-order", "anneal-restart",
               [dict(neighbour_scale=0.05, cooling=0.99), dict(neighbour_scale=0.05, cooling=0.9),
                dict(neighbour_scale=0.15, cooling=0.9)],
               note="the original's algorithm, batched"),
        Method("anneal-metropolis", "zeroth-order", "anneal-metropolis",
               [dict(neighbour_scale=0.05, temperature0=0.05), dict(neighbour_scale=0.05, temperature0=0.01),
                dict(neighbour_scale=0.15, temperature0=0.01)]),
    ]
    if evosax:
        m += [
            Method("evosax-cma-es", "zeroth-order", "cma-es",
                   [dict(std_init=0.2), dict(std_init=0.1), dict(std_init=0.3)]),
            Method("evosax-open-es", "zeroth-order", "open-es",
                   [dict(std_init=0.1, learning_rate=0.05), dict(std_init=0.05, learning_rate=0.02),
                    dict(std_init=0.2, learning_rate=0.1)]),
        ]
    scales = [dict(loss_scale=10.0), dict(loss_scale=1.0), dict(loss_scale=100.0)]
    sm_scales = [dict(loss_scale=10.0, sigma=0.02), dict(loss_scale=10.0, sigma=0.05),
                 dict(loss_scale=100.0, sigma=0.02)]
    lbfgsb_note = "starts run one after another (see optimize.jaxopt_lbfgsb)"
    m += [
        Method("optimistix-bfgs", "gradient", "bfgs", scales),
        Method("optimistix-ncg", "gradient", "ncg", scales),
        Method("optimistix-gd", "gradient", "gd",
               [dict(learning_rate=10.0), dict(learning_rate=1.0), dict(learning_rate=100.0)]),
        Method("jaxopt-lbfgsb", "gradient", "lbfgsb", scales, options=dict(vmap_starts=False), note=lbfgsb_note),
        Method("jaxopt-pg", "gradient", "projected-gradient",
               [dict(stepsize=1.0), dict(stepsize=0.1), dict(stepsize=10.0)]),
        Method("optax-adam", "gradient", "adam",
               [dict(learning_rate=0.03), dict(learning_rate=0.01), dict(learning_rate=0.1)]),
        Method("optimistix-bfgs-smoothed", "smoothed gradient", "bfgs", sm_scales, smoothed=True),
        Method("optimistix-ncg-smoothed", "smoothed gradient", "ncg", sm_scales, smoothed=True),
        Method("optimistix-gd-smoothed", "smoothed gradient", "gd",
               [dict(learning_rate=10.0, sigma=0.02), dict(learning_rate=10.0, sigma=0.05),
                dict(learning_rate=100.0, sigma=0.02)], smoothed=True),
        Method("jaxopt-lbfgsb-smoothed", "smoothed gradient", "lbfgsb", sm_scales, smoothed=True,
               options=dict(vmap_starts=False)),
        Method("jaxopt-pg-smoothed", "smoothed gradient", "projected-gradient",
               [dict(stepsize=1.0, sigma=0.02), dict(stepsize=1.0, sigma=0.05), dict(stepsize=10.0, sigma=0.02)],
               smoothed=True),
        Method("optax-adam-smoothed", "smoothed gradient", "adam",
               [dict(learning_rate=0.03, sigma=0.02), dict(learning_rate=0.03, sigma=0.05),
                dict(learning_rate=0.1, sigma=0.02)], smoothed=True),
        Method("optax-adam-first-order", "smoothed gradient", "adam",
               [dict(learning_rate=0.03, sigma=0.02), dict(learning_rate=0.03, sigma=0.05),
                dict(learning_rate=0.1, sigma=0.02)], estimator="first_order", note="fresh noise every step"),
        Method("optax-adam-zeroth-order", "zeroth-order", "adam",
               [dict(learning_rate=0.03, sigma=0.05), dict(learning_rate=0.03, sigma=0.02),
                dict(learning_rate=0.1, sigma=0.05)], estimator="zeroth_order",
               note="Gaussian (ES) gradient estimator"),
        Method("hybrid-anneal-bfgs", "hybrid", "hybrid",
               [dict(fraction=0.5, neighbour_scale=0.05, cooling=0.9, loss_scale=10.0),
                dict(fraction=0.75, neighbour_scale=0.05, cooling=0.9, loss_scale=10.0),
                dict(fraction=0.5, neighbour_scale=0.05, cooling=0.9, loss_scale=100.0)]),
    ]
    return m


def build_methods(settings) -> list[Method]:
    """The table restricted to ``settings.methods`` (if given) with ``settings.allowance``
    configurations per method.

    Raises:
        SystemExit: an unknown method name.
    """
    from snakejax.search import optimize

    m = table(optimize.evosax_available())
    if settings.methods:
        unknown = set(settings.methods) - {x.name for x in m}
        if unknown:
            raise SystemExit(f"unknown --methods {sorted(unknown)}; choose from {[x.name for x in m]}")
        m = [x for x in m if x.name in settings.methods]
    return [dataclasses.replace(x, grid=x.grid[: settings.allowance]) for x in m]
