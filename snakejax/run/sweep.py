"""Sweeps of training plans on Dask: one point is one :class:`~snakejax.run.plan.TrainConfig`.

A :class:`SweepPlan` is a base plan, fields swept on a grid (the cartesian product of listed
values) and/or drawn at random (``n_random`` draws of every random field: uniform ``lo:hi``,
log-uniform ``log:lo:hi``, an integer ``int:lo:hi``, or a choice among listed values), times a
list of seeds.  Every point is validated when the plan is resolved (a bad value is one error
naming the point and the field) and runs as :func:`snakejax.train` into its own run folder,
``points/<id>/`` (``id`` a hash of the point's whole plan), as one task of a Dask cluster
(``distributed``): a :class:`~distributed.LocalCluster` of worker processes by default, or an
existing scheduler's address, so the same sweep runs on a laptop or on many hosts; Dask does
the scheduling.

Nothing is lost:

* a point whose folder holds a finished run (``summary.json``) is read back, not re-run, so
  running the same sweep again (or a larger one into the same folder) runs only the new points;
* a point whose worker dies is re-run by Dask on another worker, resuming the run folder's
  checkpoint, and a resumed run ends with exactly the result of an uninterrupted one;
* a point that fails (bad physics, a blow-up refused by the run) is a row with its error, and
  the others go on.

Written into the sweep folder: ``sweep.json`` (the plan), ``sweep.csv`` (one tidy row per
point: its id, the swept fields, the seed, the metric and the run's numbers, status; rewritten
atomically as points finish), ``sweep.parquet`` when pandas and pyarrow are installed, and
``sweep.png`` (the metric against every swept field: the mean over seeds with a 95 % t-interval
across seeds of each value's mean over the other fields).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import itertools
import json
import math
import pathlib
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np

from .folder import write_atomic
from .plan import TrainConfig, _plain

METRICS = ("expected", "best")
"""``expected``: the run's closing re-score (mean over fresh nudged copies); ``best``: the best
score the search saw (optimistic: it selects lucky draws)."""
SCALAR_TYPES = {"int": int, "float": float, "str": str, "bool": bool}
COLUMNS = ("point", "seed", "status", "metric", "expected_mean", "expected_se", "expected_std", "expected_nominal",
           "best_speed", "best_se", "evaluations", "sim_steps", "wall_time_s", "run_dir", "error")
"""``sweep.csv`` columns, after ``point`` the swept fields come before ``seed``."""


def sweepable_fields() -> dict[str, str]:
    """The plan fields a sweep can vary → their type (``int``, ``float``, ``str``, ``bool``)."""
    return {f.name: f.type for f in dataclasses.fields(TrainConfig) if f.type in SCALAR_TYPES}


def _field(name: str) -> str:
    field = name.strip().replace("-", "_")
    known = sweepable_fields()
    if field not in known:
        raise ValueError(f"{name!r} is not a sweepable plan field; known: {', '.join(sorted(known))}")
    return field


def _value(field: str, text):
    """``text`` as a value of plan field ``field`` (a string from the command line, or a value)."""
    kind = sweepable_fields()[field]
    if not isinstance(text, str):
        return text
    s = text.strip()
    try:
        if kind == "bool":
            if s.lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError
            return s.lower() in ("true", "1", "yes")
        if kind == "int":
            x = float(s)
            if not x.is_integer():
                raise ValueError
            return int(x)
        return SCALAR_TYPES[kind](s)
    except ValueError:
        raise ValueError(f"{field}: {s!r} is not a{'n' if kind == 'int' else ''} {kind}") from None


@dataclasses.dataclass(frozen=True)
class Draw:
    """How a random field is drawn: ``kind`` ``uniform`` / ``log`` (between ``lo`` and ``hi``),
    ``int`` (an integer in [lo, hi]) or ``choice`` (one of ``values``)."""

    kind: str
    lo: float = 0.0
    hi: float = 0.0
    values: tuple = ()

    @classmethod
    def parse(cls, field: str, spec) -> Draw:
        """``"lo:hi"``, ``"log:lo:hi"``, ``"int:lo:hi"`` or ``"a,b,c"`` (a choice), or a
        sequence of values (a choice)."""
        if not isinstance(spec, str):
            values = tuple(_value(field, v) for v in spec)
            if not values:
                raise ValueError(f"{field}: a choice needs at least one value")
            return cls("choice", values=values)
        parts = spec.split(":")
        if len(parts) == 1:
            return cls("choice", values=tuple(_value(field, v) for v in spec.split(",")))
        kind = parts.pop(0) if parts[0] in ("log", "int", "uniform") else "uniform"
        if len(parts) != 2:
            raise ValueError(f"{field}: {spec!r} is not lo:hi, log:lo:hi, int:lo:hi or a list a,b,c")
        try:
            lo, hi = (float(p) for p in parts)
        except ValueError:
            raise ValueError(f"{field}: {spec!r} needs numbers, as lo:hi") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"{field}: {spec!r} needs finite lo <= hi")
        if kind == "log" and lo <= 0:
            raise ValueError(f"{field}: a log-uniform range needs lo > 0, got {spec!r}")
        if sweepable_fields()[field] in ("str", "bool"):
            raise ValueError(f"{field} is a {sweepable_fields()[field]}: list its values (a,b) instead of a range")
        return cls(kind, lo, hi)

    def sample(self, rng: np.random.Generator, field: str):
        if self.kind == "choice":
            return self.values[int(rng.integers(len(self.values)))]
        if self.kind == "int":
            return int(rng.integers(math.ceil(self.lo), math.floor(self.hi) + 1))
        x = math.exp(rng.uniform(math.log(self.lo), math.log(self.hi))) if self.kind == "log" \
            else float(rng.uniform(self.lo, self.hi))
        return int(round(x)) if sweepable_fields()[field] == "int" else x

    def text(self) -> str:
        if self.kind == "choice":
            return ",".join(str(v) for v in self.values)
        return f"{self.kind}:{self.lo:g}:{self.hi:g}"


@dataclasses.dataclass(frozen=True)
class SweepPlan:
    """What a sweep runs: ``base`` (every point's plan but the swept fields), ``grid`` (field →
    values, a cartesian product), ``random`` (field → :class:`Draw`, ``n_random`` draws seeded by
    ``sample_seed``; with a grid, every grid point gets the draws) and ``seeds`` (each point run
    with every seed).  :meth:`points` resolves and validates every point's plan."""

    base: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    grid: tuple[tuple[str, tuple], ...] = ()
    random: tuple[tuple[str, Draw], ...] = ()
    n_random: int = 0
    seeds: tuple[int, ...] = (0,)
    sample_seed: int = 0

    @classmethod
    def make(cls, base: TrainConfig | dict | None = None, grid: dict | None = None, random: dict | None = None,
             n_random: int = 0, seeds: Sequence[int] = (0,), sample_seed: int = 0) -> SweepPlan:
        """A plan from plain values: ``base`` a TrainConfig or a dict of its fields, ``grid``
        ``{field: [values] or "a,b"}``, ``random`` ``{field: "lo:hi" | "log:lo:hi" | "int:lo:hi" |
        [choices]}``."""
        if base is None:
            base = TrainConfig()
        elif isinstance(base, dict):
            base = TrainConfig(**{_field(k): _value(_field(k), v) for k, v in base.items()})
        g = []
        for name, values in (grid or {}).items():
            f = _field(name)
            vals = values.split(",") if isinstance(values, str) else list(values)
            if not vals:
                raise ValueError(f"grid {f}: no values")
            g.append((f, tuple(_value(f, v) for v in vals)))
        r = tuple((f, Draw.parse(f, spec)) for f, spec in ((_field(k), s) for k, s in (random or {}).items()))
        if isinstance(seeds, int) or not len(seeds):
            raise ValueError(f"seeds must be a non-empty list of integers, got {seeds!r}")
        return cls(base, tuple(g), r, int(n_random), tuple(int(s) for s in seeds), int(sample_seed))

    def __post_init__(self):
        fields = [f for f, _ in self.grid] + [f for f, _ in self.random]
        dup = sorted({f for f in fields if fields.count(f) > 1})
        if dup:
            raise ValueError(f"swept twice (grid and random, or twice): {', '.join(dup)}")
        if "seed" in fields:
            raise ValueError("sweep seeds with seeds=[...] (--seeds), not as a grid or random field")
        if self.random and self.n_random < 1:
            raise ValueError(f"random fields need a number of draws >= 1 (--points), got {self.n_random}")
        if self.n_random and not self.random:
            raise ValueError("a number of random draws (--points) needs random fields (--random FIELD=...)")
        if any(s < 0 for s in self.seeds) or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must be distinct non-negative integers, got {list(self.seeds)}")

    @property
    def swept(self) -> tuple[str, ...]:
        """The swept fields, grid first."""
        return tuple(f for f, _ in self.grid) + tuple(f for f, _ in self.random)

    def settings(self) -> list[dict]:
        """Every point's swept values (before the seeds), in order."""
        grid = [dict(zip([f for f, _ in self.grid], combo, strict=True))
                for combo in itertools.product(*[v for _, v in self.grid])]
        if not self.random:
            return grid
        rng = np.random.default_rng(self.sample_seed)
        draws = [{f: d.sample(rng, f) for f, d in self.random} for _ in range(self.n_random)]
        return [{**g, **d} for g in grid for d in draws]

    def points(self) -> list[tuple[dict, TrainConfig]]:
        """(swept values with the seed, the point's plan) for every point, each validated: a bad
        value raises ``ValueError`` naming the point."""
        out = []
        for values in self.settings():
            for seed in self.seeds:
                v = {**values, "seed": seed}
                try:
                    config = dataclasses.replace(self.base, **v)
                except ValueError as e:
                    what = ", ".join(f"{k}={_plain(x)}" for k, x in v.items())
                    raise ValueError(f"sweep point {what}: {e}") from None
                out.append((v, config))
        if not out:
            raise ValueError("the sweep has no points")
        return out

    def record(self) -> dict:
        """The plan as ``sweep.json`` holds it."""
        return {"base": dataclasses.asdict(self.base), "grid": {f: list(v) for f, v in self.grid},
                "random": {f: d.text() for f, d in self.random}, "n_random": self.n_random,
                "seeds": list(self.seeds), "sample_seed": self.sample_seed}


def point_id(config: TrainConfig) -> str:
    """A point's folder name: 12 hex digits of a hash of its whole plan."""
    return hashlib.sha256(json.dumps(dataclasses.asdict(config), sort_keys=True).encode()).hexdigest()[:12]


def run_point(config: dict, folder: str) -> dict:
    """One sweep point (a Dask task): :func:`snakejax.train` of the plan ``config`` (a
    TrainConfig as a dict) into ``folder``, resuming what a killed worker left there; a finished
    folder is read back.  Returns the run's summary."""
    from .loop import train

    folder = pathlib.Path(folder)
    done = folder / "summary.json"
    if done.is_file():
        return json.loads(done.read_text())
    plan = TrainConfig.from_dict(config, where=str(folder))
    resume = (folder / "config.json").is_file()
    if resume and TrainConfig.from_json(folder / "config.json") != plan:
        raise ValueError(f"{folder} holds another plan's run (remove it to re-run this point)")
    return train(None if resume else plan, folder, resume=resume, progress=False, figures=False)


def _row(values: dict, swept: Sequence[str], summary: dict | None, metric: str, folder: pathlib.Path,
         error: str | None = None) -> dict:
    row = {"point": folder.name, **{f: values[f] for f in swept}, "seed": values["seed"], "run_dir": str(folder)}
    if summary is None:
        return {**row, "status": "failed", "metric": float("nan"), "error": error or ""}
    ex = summary.get("expected") or {}
    row.update(status="done", expected_mean=ex.get("mean", float("nan")), expected_se=ex.get("se", float("nan")),
               expected_std=ex.get("std", float("nan")), expected_nominal=ex.get("nominal", float("nan")),
               best_speed=summary["best_speed"], best_se=summary.get("best_se"),
               evaluations=summary["evaluations"], sim_steps=summary["sim_steps"],
               wall_time_s=summary["wall_time"], error="")
    row["metric"] = row["expected_mean"] if metric == "expected" else row["best_speed"]
    return row


def write_table(path: pathlib.Path, rows: list[dict], swept: Sequence[str]) -> None:
    """``sweep.csv``: one row per point in plan order (atomically)."""
    cols = ["point", *swept, *COLUMNS[1:]]
    text = io.StringIO(newline="")
    w = csv.DictWriter(text, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})
    write_atomic(path, text.getvalue().encode())


def write_parquet(path: pathlib.Path, rows: list[dict]) -> bool:
    """``sweep.parquet`` where pandas and pyarrow are installed; returns whether it was written."""
    try:
        import pandas as pd
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    frame = pd.DataFrame(rows)
    write_atomic(path, lambda fh: frame.to_parquet(fh, index=False))
    return True


_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
         2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)
"""Student's t 97.5 % quantile for 1..30 degrees of freedom (1.96 beyond)."""


def interval(values: Sequence[float]) -> tuple[float, float]:
    """(mean, half-width of the 95 % t-interval) of ``values`` (NaNs left out; half-width NaN for
    fewer than two)."""
    x = np.asarray([v for v in values if np.isfinite(v)], float)
    if x.size == 0:
        return float("nan"), float("nan")
    if x.size == 1:
        return float(x[0]), float("nan")
    t = _T975[x.size - 2] if x.size - 1 <= len(_T975) else 1.96
    return float(x.mean()), float(t * x.std(ddof=1) / math.sqrt(x.size))


def field_effects(rows: list[dict], field: str) -> list[tuple[object, float, float, int]]:
    """For each value of ``field``: (value, mean over seeds, 95 % half-width across seeds, seeds),
    where each seed's number is its mean metric over the points with that value."""
    out = []
    values = sorted({r[field] for r in rows}, key=lambda v: (isinstance(v, str), v))
    for v in values:
        per_seed = {}
        for r in rows:
            if r[field] == v and r["status"] == "done" and np.isfinite(r["metric"]):
                per_seed.setdefault(r["seed"], []).append(r["metric"])
        means = [float(np.mean(m)) for m in per_seed.values()]
        m, h = interval(means)
        out.append((v, m, h, len(means)))
    return out


def plot(path: pathlib.Path, rows: list[dict], swept: Sequence[str], metric: str, title: str = "") -> None:
    """``sweep.png``: the metric against every swept field (mean over seeds ± 95 % interval)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fields = list(swept) or ["seed"]
    fig, axes = plt.subplots(1, len(fields), figsize=(max(6.0, 4.2 * len(fields)), 3.8), squeeze=False)
    label = "expected speed (length/s)" if metric == "expected" else "best score seen (length/s)"
    for ax, f in zip(axes[0], fields, strict=True):
        eff = field_effects(rows, f)
        xs = [e[0] for e in eff]
        numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs)
        pos = np.asarray(xs, float) if numeric else np.arange(len(xs))
        ax.errorbar(pos, [e[1] for e in eff], yerr=[0 if not np.isfinite(e[2]) else e[2] for e in eff],
                    fmt="o-", capsize=4, color="#2f6fdf")
        if not numeric:
            ax.set_xticks(pos, [str(x) for x in xs])
        elif len(xs) > 2 and min(xs) > 0 and max(xs) / min(xs) > 20:
            ax.set_xscale("log")
        ax.set_xlabel(f)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(label)
    n_seeds = len({r["seed"] for r in rows})
    fig.suptitle((title + "\n" if title else "") + f"mean over {n_seeds} seed{'s' if n_seeds != 1 else ''} "
                 "± 95 % t-interval across seeds\n(each seed: its mean over the points with that value)", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_atomic(path, buf.getvalue())


@dataclasses.dataclass
class SweepResult:
    """What :func:`sweep` returns: the rows (plan order), how many points were read back from
    earlier runs (``reused``) and run now (``ran``), and the files written."""

    rows: list[dict]
    reused: int
    ran: int
    files: list[str]


@contextlib.contextmanager
def _workers_skip_main():
    """While the local cluster lives, its worker processes (started by ``spawn``, also when one
    is restarted after a death) do not re-run the calling script: ``spawn`` re-imports
    ``__main__`` from its ``__file__`` or ``__spec__``, so a script without an ``if __name__ ==
    "__main__":`` guard would run again in every worker.  The points' function lives in this
    module, so the workers need nothing of ``__main__``; both attributes come back afterwards."""
    main = sys.modules.get("__main__")
    saved = {k: main.__dict__[k] for k in ("__file__", "__spec__") if main is not None and k in main.__dict__}
    try:
        if main is not None:
            main.__dict__.pop("__file__", None)
            if "__spec__" in saved:
                main.__spec__ = None
        yield
    finally:
        if main is not None:
            main.__dict__.update(saved)


def _client(scheduler: str | None, workers: int, threads: int):
    from distributed import Client, LocalCluster

    if scheduler is not None:
        return Client(scheduler), None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           env={"SNAKEJAX_THREADS": str(threads)})
    return Client(cluster), cluster


def sweep(plan: SweepPlan, out, *, metric: str = "expected", scheduler: str | None = None, workers: int = 2,
          threads: int = 1, retries: int = 2, progress: Callable[[str], None] | None = None,
          client=None) -> SweepResult:
    """Run every point of ``plan`` into ``out/points/<id>/`` on Dask and write the table and plot.

    ``scheduler``: the address of a running Dask scheduler (``tcp://host:8786``); by default a
    :class:`~distributed.LocalCluster` of ``workers`` processes, each kernel call on ``threads``
    threads, is started and closed.  ``client``: an existing :class:`~distributed.Client`
    instead.  ``retries``: re-runs of a point that raised (a dead worker's point is rescheduled
    by Dask on its own).  ``progress`` receives one line per finished point."""
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {METRICS}, got {metric!r}")
    if metric == "expected" and plan.base.rescore < 2:
        raise ValueError(f"metric 'expected' needs rescore >= 2 nudged copies per point, got {plan.base.rescore}")
    for name, v in (("workers", workers), ("threads", threads)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    out = pathlib.Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out} is a file, not a sweep folder")
    points = plan.points()
    (out / "points").mkdir(parents=True, exist_ok=True)
    write_atomic(out / "sweep.json", (json.dumps(plan.record(), indent=2) + "\n").encode())
    say = progress or (lambda line: None)
    swept = plan.swept
    rows: list[dict | None] = [None] * len(points)
    todo = []
    for i, (values, config) in enumerate(points):
        folder = out / "points" / point_id(config)
        done = folder / "summary.json"
        if done.is_file():
            rows[i] = _row(values, swept, json.loads(done.read_text()), metric, folder)
        else:
            todo.append((i, values, config, folder))
    reused = len(points) - len(todo)
    say(f"{len(points)} points: {reused} finished earlier (kept), {len(todo)} to run")
    files = [str(out / "sweep.json")]
    if todo:
        own = client is None
        cluster = None
        quiet = contextlib.ExitStack()
        if own:
            if scheduler is None:
                quiet.enter_context(_workers_skip_main())
            client, cluster = _client(scheduler, workers, threads)
        try:
            from distributed import as_completed

            futures = {}
            for i, values, config, folder in todo:
                fut = client.submit(run_point, dataclasses.asdict(config), str(folder), key=f"snakejax-point-{folder.name}",
                                    pure=False, retries=retries)
                futures[fut] = (i, values, folder)
            t0 = time.perf_counter()
            for k, fut in enumerate(as_completed(list(futures)), 1):
                i, values, folder = futures[fut]
                try:
                    rows[i] = _row(values, swept, fut.result(), metric, folder)
                except Exception as e:  # noqa: BLE001 - a failed point is a row, the sweep goes on
                    rows[i] = _row(values, swept, None, metric, folder, f"{type(e).__name__}: {e}".splitlines()[0])
                r = rows[i]
                what = " ".join(f"{f}={values[f]}" for f in (*swept, "seed"))
                score = f"{metric} {r['metric']:.4f}" if r["status"] == "done" else f"failed ({r['error']})"
                say(f"[{k}/{len(todo)}] {what}: {score}  ({time.perf_counter() - t0:.0f} s)")
                write_table(out / "sweep.csv", [r for r in rows if r is not None], swept)
        finally:
            if own:
                client.close()
                if cluster is not None:
                    cluster.close()
            quiet.close()
    done_rows = [r for r in rows if r is not None]
    write_table(out / "sweep.csv", done_rows, swept)
    files.append(str(out / "sweep.csv"))
    if write_parquet(out / "sweep.parquet", done_rows):
        files.append(str(out / "sweep.parquet"))
    plot(out / "sweep.png", done_rows, swept, metric)
    files.append(str(out / "sweep.png"))
    return SweepResult(done_rows, reused, len(todo), files)


def read_table(path) -> list[dict]:
    """``sweep.csv`` back as rows (numbers as floats, empty cells as None)."""
    rows = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            row = {}
            for k, v in r.items():
                if v == "":
                    row[k] = None
                    continue
                try:
                    row[k] = float(v) if k not in ("point", "status", "run_dir", "error") else v
                except ValueError:
                    row[k] = v
            rows.append(row)
    return rows

