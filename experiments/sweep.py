"""Batched hyperparameter sweeps of the annealing: population, cooling, neighbour scale, N tents, gait timing.

    python experiments/sweep.py [--out results/sweep] [--quick]
        [--population 8,16] [--cooling 0.8,0.95] [--neighbour-scale 0.03,0.1] [--n-nodes 5,9]
        [--march-time 2,3] [--max-pause 2] [--seeds 1] [--evals 64] [--cycles 1]
        [--random N] [--vmap-width 8]

Each *point* is one annealing run (:func:`snakejax.search.anneal.anneal_scan`, restart strategy by
default) with a fixed budget of ``--evals`` candidate evaluations: ``iterations = evals //
population``, so populations are compared at equal cost.  The objective is the original's
(forward speed, 0 if fallen) over ``--cycles`` march/pause cycles (default 1, a 5-s window,
to keep a sweep affordable; the original used 3) at dt = 2 ms, float32.

Batching.  Cooling and neighbour scale are traced leaves of
:class:`~snakejax.search.anneal.AnnealConfig` and the seed is a key, so points that differ only in
those run as one ``jax.vmap(anneal_scan)`` over configs, ``--vmap-width`` at a time (the
candidates of all of them form one native batch of the engine, (width, population), per
iteration).  Population, N tents and
the gait timing change shapes or the compiled program: each combination is a separate
*group*, compiled once.

Noise.  The rollouts are chaotic (a 1e-6 nudge moves a score by ±0.1–0.2 length/s), so the
best score an annealing run *saw* is optimistic.  After the run, its best controller and
population − 1 copies nudged by 1e-6 of each range are scored again, as one more iteration
of the same compiled program: ``reeval_mean`` (over the copies that did not blow up or run
out of horizon, ``reeval_valid`` of them) is the number to compare points by (the default
``--metric``).

Grid or random.  By default the sweep is the grid (cartesian product) of the lists given.
``--random N`` instead draws N points (seeded by ``--seed``): population, N tents and timing
from their lists, cooling uniformly and neighbour scale log-uniformly between the smallest
and largest value listed.

Resume.  Every finished point is appended (flushed) to ``sweep.csv``, keyed by a
``point_id`` hashed from its settings; a restarted sweep in the same ``--out`` skips the
points already there and runs only the rest.  The budget settings are kept in
``sweep_config.json`` and a restart with different ones is refused.

Writes into ``--out``: ``sweep.csv`` (one row per point), ``sweep_curves.csv`` (tidy: point,
iteration, best so far, population mean), ``sweep_heatmap.png`` (mean metric over the other
dimensions for two pairs of hyperparameters), ``best.json`` and ``sweep_config.json``.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import itertools
import json
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import common  # noqa: E402

AXES = ("population", "cooling", "neighbour_scale", "n_nodes", "march_time", "max_pause", "seed")
STATIC = ("population", "n_nodes", "march_time", "max_pause")
ROWS = (
    "point_id",
    *AXES,
    "iterations",
    "evaluations",
    "best_score",
    "reeval_mean",
    "reeval_std",
    "reeval_valid",
    "valid_fraction",
    "final_r",
    "group",
    "wall_time_s",
)
CURVES = ("point_id", "iteration", "evaluations", "best_score", "population_mean", "valid_fraction")
METRICS = ("reeval_mean", "best_score")
REEVAL_NUDGE = 1e-6

FULL = dict(
    population="8,16",
    cooling="0.8,0.95",
    neighbour_scale="0.03,0.1",
    n_nodes="5,9",
    march_time="2,3",
    max_pause="2",
    evals=64,
    cycles=1,
)
QUICK = dict(
    population="4",
    cooling="0.5,0.9",
    neighbour_scale="0.05,0.2",
    n_nodes="5,9",
    march_time="0.5",
    max_pause="0.3",
    evals=8,
    cycles=1,
)


def reevaluating(strategy, iterations: int, nudge: float = REEVAL_NUDGE):
    """Wrap ``strategy`` so that iteration ``iterations`` (0-based: the one after the search)
    re-scores the best controller and population − 1 copies nudged by ``nudge`` of each range
    instead of searching, and leaves the state as it was.  The last record's ``mean`` and
    ``std`` are then the re-evaluation's (over its valid copies); the search is untouched.

    One more iteration of the same program, rather than a second rollout after it, keeps a
    single rollout in the compiled graph (compile time is dominated by it)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from snakejax import anneal

    class Reevaluating(anneal.Strategy):
        # after Strategy's own fields (lower, upper, start=None): every field needs a default
        inner: anneal.Strategy | None = None
        n_search: int = eqx.field(static=True, default=0)
        scale: float = eqx.field(static=True, default=1e-6)

        def init(self, key, config):
            return self.inner.init(key, config)

        def ask(self, key, state, config):
            pop = self.inner.ask(key, state, config)
            noise = self.scale * (self.upper - self.lower) * jax.random.normal(key, pop.shape, pop.dtype)
            copies = jnp.clip(state.best_params + noise.at[0].set(0.0), self.lower, self.upper)
            return jnp.where(state.iteration >= self.n_search, copies, pop)

        def tell(self, key, state, population, scores, valid, config):
            new = self.inner.tell(key, state, population, scores, valid, config)
            done = eqx.tree_at(lambda s: s.iteration, state, state.iteration + 1)
            final = state.iteration >= self.n_search
            return jax.tree_util.tree_map(lambda a, b: jnp.where(final, a, b), done, new)

    return Reevaluating(strategy.lower, strategy.upper, inner=strategy, n_search=int(iterations), scale=float(nudge))


@functools.lru_cache(maxsize=16)
def compiled_group(spec, layout, objective, n_steps, population, iterations, dt, slope, strategy_name):
    """The jitted ``run(configs, keys)`` for one static group: ``configs`` an
    :class:`~snakejax.search.anneal.AnnealConfig` whose traced leaves have a leading axis W and
    ``keys`` (W, 2).  Returns per point the final :class:`~snakejax.search.anneal.AnnealState` and
    the stacked :class:`~snakejax.search.anneal.IterationRecord` (W, iterations + 1): ``iterations``
    of search, then the re-evaluation (:func:`reevaluating`)."""
    import jax
    import jax.numpy as jnp

    from snakejax import ContactParams, Plane, anneal, make_system, rollout

    f = jnp.float32
    lo, hi = (jnp.asarray(b, f) for b in layout.bounds())
    inner = {"restart": anneal.RestartAnnealing, "metropolis": anneal.MetropolisAnnealing}[strategy_name](lo, hi)
    strategy = reevaluating(inner, iterations)
    contact = jax.tree_util.tree_map(lambda x: x.astype(f) if hasattr(x, "dtype") else x, ContactParams())
    system = make_system(spec, contact=contact, terrain=Plane(slope), dtype=f)

    def score(pop):
        out = rollout(system, pop, jnp.asarray(dt, f), n_steps, layout=layout, config=objective)
        return out.score, out.valid

    # The candidates of all W points of a vmapped call form one native batch (W, population)
    # of the engine: under a plain vmap its materialisation barriers would turn into selects
    # (far slower to compile), so the batching rule calls the batched rollout directly.
    @jax.custom_batching.custom_vmap
    def evaluate_fn(pop):
        return score(pop)

    @evaluate_fn.def_vmap
    def _evaluate_batched(axis_size, in_batched, pop):
        (batched,) = in_batched
        return score(pop), (batched, batched)

    def point(config, key):
        return anneal.anneal_scan(strategy, config, evaluate_fn, key, iterations + 1)

    return jax.jit(jax.vmap(point))


def point_id(point: dict, settings: dict) -> str:
    """Stable 12-hex id of a point's hyperparameters and the sweep's budget settings."""
    d = {k: point[k] for k in AXES} | {k: settings[k] for k in sorted(settings)}
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


def grid_points(space: dict, seeds: int) -> list[dict]:
    """Cartesian product of the value lists in ``space`` (keys of ``AXES`` but seed) × seeds."""
    keys = [k for k in AXES if k != "seed"]
    return [
        dict(zip(keys, combo, strict=True), seed=s)
        for combo in itertools.product(*(space[k] for k in keys))
        for s in range(seeds)
    ]


def random_points(space: dict, n: int, seed: int) -> list[dict]:
    """``n`` random points: static axes drawn from their lists, cooling uniform and neighbour
    scale log-uniform between their listed extremes; seeds 0..n−1."""
    rng = np.random.default_rng(seed)
    pts = []
    for i in range(n):
        p = {k: space[k][rng.integers(len(space[k]))] for k in STATIC}
        c = space["cooling"]
        p["cooling"] = round(float(rng.uniform(min(c), max(c))), 6)
        ns = space["neighbour_scale"]
        p["neighbour_scale"] = round(float(np.exp(rng.uniform(np.log(min(ns)), np.log(max(ns))))), 6)
        p["seed"] = i
        pts.append(p)
    return pts


def run_points(points, settings, out, width=8, log=print) -> int:
    """Run the points not yet in ``out/sweep.csv``, group by group, appending rows per chunk.
    Returns how many points were run."""
    import jax
    import jax.numpy as jnp

    from snakejax import ControllerLayout, WormSpec, anneal, horizon_steps

    common.repair_csv(out / "sweep.csv", ROWS)  # drop a row torn by a kill
    done = {r["point_id"] for r in common.read_csv(out / "sweep.csv")}
    # curves of points whose row never made it (killed in between) are redone with them
    common.repair_csv(out / "sweep_curves.csv", CURVES, keep=lambda r: r["point_id"] in done)
    todo = [p for p in points if p["point_id"] not in done]
    log(f"{len(points)} points: {len(points) - len(todo)} already in {out / 'sweep.csv'}, {len(todo)} to run")
    groups: dict = {}
    for p in todo:
        groups.setdefault(tuple(p[k] for k in STATIC), []).append(p)
    spec = WormSpec()
    for gi, (key, members) in enumerate(groups.items()):
        population, n_nodes, march_time, max_pause = key
        layout = ControllerLayout(n_muscles=spec.n_muscles, n_nodes=int(n_nodes))
        objective = common.objective_config(march_time=march_time, max_pause=max_pause, n_cycles=settings["cycles"])
        n_steps = horizon_steps(objective, settings["dt"])
        iterations = max(1, settings["evals"] // population)
        fn = compiled_group(
            spec,
            layout,
            objective,
            n_steps,
            int(population),
            iterations,
            settings["dt"],
            settings["slope"],
            settings["strategy"],
        )
        group = "pop{}_N{}_march{:g}_pause{:g}".format(*key)
        W = min(width, len(members))
        for i in range(0, len(members), W):
            t0 = time.perf_counter()
            part = members[i : i + W]
            pad = part + [part[-1]] * (W - len(part))
            cfgs = [
                anneal.AnnealConfig(
                    population=int(population),
                    r0=settings["r0"],
                    cooling=p["cooling"],
                    neighbour_scale=p["neighbour_scale"],
                )
                for p in pad
            ]
            cfg = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs).astype(jnp.float32), *cfgs)
            keys = jnp.stack([jax.random.PRNGKey(int(p["seed"])) for p in pad])
            state, recs = fn(cfg, keys)
            rec = {
                k: np.asarray(getattr(recs, k), np.float64)
                for k in ("best_score", "mean", "std", "valid_fraction", "evaluations")
            }
            wall = (time.perf_counter() - t0) / len(part)
            rows, curves = [], []
            for j, p in enumerate(part):
                rows.append(
                    dict(
                        p,
                        iterations=iterations,
                        evaluations=int(rec["evaluations"][j, iterations - 1]),
                        best_score=float(np.asarray(state.best_score)[j]),
                        reeval_mean=rec["mean"][j, -1],
                        reeval_std=rec["std"][j, -1],
                        reeval_valid=rec["valid_fraction"][j, -1],
                        valid_fraction=float(rec["valid_fraction"][j, :-1].mean()),
                        final_r=float(np.asarray(state.r)[j]),
                        group=group,
                        wall_time_s=wall,
                    )
                )
                for it in range(iterations):
                    curves.append(
                        dict(
                            point_id=p["point_id"],
                            iteration=it + 1,
                            evaluations=int(rec["evaluations"][j, it]),
                            best_score=rec["best_score"][j, it],
                            population_mean=rec["mean"][j, it],
                            valid_fraction=rec["valid_fraction"][j, it],
                        )
                    )
            common.append_csv(curves, out / "sweep_curves.csv", CURVES)
            common.append_csv(rows, out / "sweep.csv", ROWS)  # after the curves: a listed point is complete
            log(
                f"  group {gi + 1}/{len(groups)} {group}: points {i + 1}-{i + len(part)} of {len(members)}, "
                f"{iterations} iterations, {wall * len(part):.1f} s; best reeval "
                f"{max(r['reeval_mean'] for r in rows):.4f}"
            )
    return len(todo)


INTS = ("population", "n_nodes", "seed", "iterations", "evaluations")


def _typed(rows):
    """CSV rows (strings) → numbers (ints for counts, floats otherwise; ids stay strings)."""
    out = []
    for r in rows:
        d = dict(r)
        for k in ROWS:
            if k in ("point_id", "group"):
                continue
            d[k] = int(r[k]) if k in INTS else common.num(r[k])
        out.append(d)
    return out


def plot_heatmaps(rows, pairs, metric="reeval_mean", path=None):
    """One panel per (x, y) pair: the metric averaged over every other dimension, as a
    heatmap when both axes have few distinct values, else a scatter.  Returns the figure."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(pairs), figsize=(5.4 * len(pairs), 4.3), squeeze=False)
    for ax, (x, y) in zip(axes[0], pairs, strict=True):
        xs, ys = sorted({r[x] for r in rows}), sorted({r[y] for r in rows})
        if len(xs) <= 10 and len(ys) <= 10:
            m = np.full((len(ys), len(xs)), np.nan)
            for iy, vy in enumerate(ys):
                for ix, vx in enumerate(xs):
                    v = [r[metric] for r in rows if r[x] == vx and r[y] == vy]
                    m[iy, ix] = np.mean(v) if v else np.nan
            im = ax.imshow(m, origin="lower", cmap="viridis", aspect="auto")
            for iy in range(len(ys)):
                for ix in range(len(xs)):
                    if np.isfinite(m[iy, ix]):
                        light = m[iy, ix] > np.nanmin(m) + 0.6 * (np.nanmax(m) - np.nanmin(m))
                        ax.text(
                            ix,
                            iy,
                            f"{m[iy, ix]:.3f}",
                            ha="center",
                            va="center",
                            fontsize=8,
                            color="k" if light else "w",
                        )
            ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
            ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
        else:
            im = ax.scatter([r[x] for r in rows], [r[y] for r in rows], c=[r[metric] for r in rows], cmap="viridis")
            ax.set_xscale("log" if x == "neighbour_scale" else "linear")
        fig.colorbar(im, ax=ax, label=f"{metric} (length units / s)")
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        ax.set_title(f"mean over the other dimensions ({len(rows)} points)", fontsize=9)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def best_point(rows, metric="reeval_mean") -> dict:
    """The point with the largest ``metric`` and the mean metric of each value of each axis."""
    best = max(rows, key=lambda r: r[metric])
    marginals = {
        k: {f"{v:g}": float(np.mean([r[metric] for r in rows if r[k] == v])) for v in sorted({r[k] for r in rows})}
        for k in AXES
        if k != "seed"
    }
    return dict(
        metric=metric,
        best={k: best[k] for k in ("point_id", *AXES, "best_score", "reeval_mean", "reeval_std", "iterations")},
        marginal_means=marginals,
        points=len(rows),
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/sweep", help="output folder (default results/sweep)")
    p.add_argument("--quick", action="store_true", help="8 tiny points in 2 groups, 0.8-s objective (< 1 min)")
    for k in ("population", "cooling", "neighbour_scale", "n_nodes", "march_time", "max_pause"):
        p.add_argument("--" + k.replace("_", "-"), default=None, help=f"comma-separated values (default {FULL[k]})")
    p.add_argument("--seeds", type=int, default=1, help="annealing seeds per grid point (default 1)")
    p.add_argument("--evals", type=int, default=None, help="candidate evaluations per point (default 64)")
    p.add_argument("--cycles", type=int, default=None, help="march/pause cycles in the objective (default 1)")
    p.add_argument("--dt", type=float, default=2e-3)
    p.add_argument("--slope", type=float, default=0.0)
    p.add_argument("--r0", type=float, default=1.0, help="initial exploration factor r (default 1)")
    p.add_argument("--strategy", choices=("restart", "metropolis"), default="restart")
    p.add_argument("--random", type=int, default=None, metavar="N", help="N random points instead of the grid")
    p.add_argument("--seed", type=int, default=0, help="seed of the random point draw")
    p.add_argument("--vmap-width", type=int, default=8, help="points per vmapped call (default 8)")
    p.add_argument("--metric", choices=METRICS, default="reeval_mean")
    p.add_argument(
        "--heatmap",
        default="neighbour_scale:cooling,n_nodes:population",
        help="x:y pairs of the heatmap panels (default neighbour_scale:cooling,n_nodes:population)",
    )
    args = p.parse_args(argv)
    common.setup_jax()
    t0 = time.perf_counter()
    base = QUICK if args.quick else FULL
    space = {}
    for k in ("population", "n_nodes"):
        space[k] = common.parse_ints(getattr(args, k) or base[k], "--" + k)
    for k in ("cooling", "neighbour_scale", "march_time", "max_pause"):
        space[k] = common.parse_floats(getattr(args, k) or base[k], "--" + k.replace("_", "-"))
    settings = dict(
        evals=args.evals or base["evals"],
        cycles=args.cycles or base["cycles"],
        dt=args.dt,
        slope=args.slope,
        r0=args.r0,
        strategy=args.strategy,
    )
    pairs = [tuple(pair.split(":")) for pair in args.heatmap.split(",")]
    if any(len(pr) != 2 or not set(pr) <= set(AXES) for pr in pairs):
        raise SystemExit(f"--heatmap: expected x:y pairs of {AXES}, got {args.heatmap!r}")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "sweep_config.json"
    if cfg_path.exists():
        have = json.loads(cfg_path.read_text())
        if have != settings:
            raise SystemExit(f"{out} holds a sweep with other settings {have}; use another --out")
    else:
        cfg_path.write_text(json.dumps(settings, indent=2) + "\n")
    points = random_points(space, args.random, args.seed) if args.random else grid_points(space, args.seeds)
    for pt in points:
        pt["point_id"] = point_id(pt, settings)
    n_run = run_points(points, settings, out, width=args.vmap_width)
    ids = {pt["point_id"] for pt in points}
    rows = [r for r in _typed(common.read_csv(out / "sweep.csv")) if r["point_id"] in ids]
    import matplotlib.pyplot as plt

    plt.close(plot_heatmaps(rows, pairs, args.metric, out / "sweep_heatmap.png"))
    best = best_point(rows, args.metric)
    best.update(settings=settings, ran=n_run, wall_time=time.perf_counter() - t0)
    (out / "best.json").write_text(json.dumps(best, indent=2) + "\n")
    b = best["best"]
    print(
        f"best of {len(rows)} points by {args.metric}: "
        + ", ".join(f"{k}={b[k]:g}" for k in AXES)
        + f" -> reeval {b['reeval_mean']:.4f} ± {b['reeval_std']:.4f} (annealing saw {b['best_score']:.4f})"
    )
    for k, m in best["marginal_means"].items():
        print(f"  mean {args.metric} by {k}: " + ", ".join(f"{v}: {x:.4f}" for v, x in m.items()))
    print(f"wrote sweep.csv, sweep_curves.csv, sweep_heatmap.png, best.json to {out} in {best['wall_time']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
