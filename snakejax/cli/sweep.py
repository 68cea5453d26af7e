"""``snakejax sweep``: grid or random sweeps of training plans on Dask.

    snakejax sweep --grid strategy=restart,cma-es --grid population=32,64 --seeds 0,1,2 --out sweeps/s
    snakejax sweep --random sigma0=log:0.02:0.5 --random population=16,32,64 --points 12 --set family=wave
    snakejax sweep --quick                                # a 4-point sweep in a few minutes
    snakejax sweep ... --scheduler tcp://HOST:8786        # on a running Dask cluster

Every point is one ``snakejax train`` plan (the defaults, then ``--set FIELD=VALUE``, then the
point's swept values and seed) run into ``OUT/points/<id>/``; the sweep writes ``sweep.csv``
(one row per point), ``sweep.png`` (the metric against each swept field, mean over seeds ±
95 % interval), ``sweep.json`` (the plan) and, with pandas and pyarrow, ``sweep.parquet``.
Running it again into the same ``--out`` keeps the finished points and runs the rest; a point
whose worker died is re-run, resuming its checkpoint (:mod:`snakejax.run.sweep`).  Fields are
``TrainConfig`` fields (``snakejax train`` flags without the dashes: ``population``,
``strategy``, ``family``, ``n_nodes``, ``slope``, ``model_ranges``, ...).
"""

from __future__ import annotations

import json
import sys

from .defaults import TRAIN
from .options import check_out_folder, comma_list, plain

SWEEPABLE = tuple(k for k, v in TRAIN.items() if isinstance(v, (int, float, str, bool)))
QUICK_BASE = {"population": 8, "iterations": 4, "march_time": 0.5, "max_pause": 0.3, "n_cycles": 1,
              "body": "permeable", "replicas": 2, "rescore": 4}
QUICK_GRID = {"strategy": "restart,metropolis"}
QUICK_SEEDS = "0,1"


def add_arguments(p):
    p.add_argument("--out", default="sweeps/sweep", help="the sweep folder (default sweeps/sweep)")
    p.add_argument("--grid", action="append", default=[], metavar="FIELD=V1,V2",
                   help="sweep FIELD over the listed values, crossed with the other grid fields (repeatable; "
                        "default: none)")
    p.add_argument("--random", action="append", default=[], metavar="FIELD=SPEC",
                   help="draw FIELD at random: lo:hi (uniform), log:lo:hi, int:lo:hi or a,b,c (a choice) "
                        "(repeatable; default: none)")
    p.add_argument("--points", type=int, default=0, help="random draws, with --random (default 0)")
    p.add_argument("--sample-seed", type=int, default=0, help="seed of the random draws (default 0)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="a plan field every point shares, instead of snakejax train's default (repeatable; "
                        "default: train's defaults)")
    p.add_argument("--seeds", default="0", help="seeds every point runs with, comma-separated (default 0)")
    p.add_argument("--metric", choices=("expected", "best"), default="expected",
                   help="what the table's metric column and the plot show: the closing re-score over fresh "
                        "nudged copies, or the best score the search saw (default expected)")
    p.add_argument("--workers", type=int, default=2,
                   help="worker processes of the local Dask cluster (default 2; not with --scheduler)")
    p.add_argument("--threads", type=int, default=1, help="threads of each worker's kernel calls (default 1)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a running Dask scheduler, e.g. tcp://host:8786 (default: start a local cluster)")
    p.add_argument("--quick", action="store_true",
                   help=f"a small sweep in a few minutes: {_text(QUICK_GRID)}, seeds {QUICK_SEEDS}, "
                        f"{_text(QUICK_BASE)} (flags given replace these) (default: off)")
    p.add_argument("--json", action="store_true", help="print one JSON object (the files and rows) (default: off)")


def _text(d: dict) -> str:
    return " ".join(f"{k}={v}" for k, v in d.items())


def _pairs(items: list[str], flag: str) -> dict:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise ValueError(f"{flag} {item!r}: give FIELD=VALUE")
        key = name.strip().replace("-", "_")
        if key not in SWEEPABLE:
            raise ValueError(f"{flag} {item!r}: {name.strip()!r} is not a plan field; known: {', '.join(SWEEPABLE)}")
        if key in out:
            raise ValueError(f"{flag} {key} given twice")
        out[key] = value.strip()
    return out


def run(args) -> int:
    grid, random, base = _pairs(args.grid, "--grid"), _pairs(args.random, "--random"), _pairs(args.set, "--set")
    seeds = args.seeds
    if args.quick:
        base = {**QUICK_BASE, **base}
        if not grid and not random:
            grid = dict(QUICK_GRID)
        if seeds == "0":
            seeds = QUICK_SEEDS
    if not grid and not random:
        raise ValueError("nothing to sweep: give --grid FIELD=V1,V2 and/or --random FIELD=SPEC --points N "
                         "(or --quick)")
    for both in sorted(set(base) & (set(grid) | set(random))):
        raise ValueError(f"--set {both} is also swept: give it once")
    if args.points < 0:
        raise ValueError(f"--points must be >= 0, got {args.points}")
    for flag, v in (("--workers", args.workers), ("--threads", args.threads)):
        if v < 1:
            raise ValueError(f"{flag} must be a positive integer, got {v}")
    if args.scheduler is not None and args.workers != 2:
        raise ValueError("--workers sizes the local cluster; with --scheduler the cluster's workers run the points")
    out = check_out_folder(args.out, "--out")
    from ..run.sweep import SweepPlan, sweep

    plan = SweepPlan.make(base, grid, random, n_random=args.points, seeds=comma_list(seeds, "--seeds", int),
                          sample_seed=args.sample_seed)
    plan.points()  # every point validated before a worker starts
    say = (lambda line: None) if args.json else (lambda line: print(line, file=sys.stderr, flush=True))
    result = sweep(plan, out, metric=args.metric, scheduler=args.scheduler, workers=args.workers,
                   threads=args.threads, progress=say)
    failed = [r for r in result.rows if r["status"] != "done"]
    if args.json:
        print(json.dumps({"out": str(out), "reused": result.reused, "ran": result.ran, "files": result.files,
                          "rows": result.rows}, default=str))
        return 1 if failed else 0
    best = max((r for r in result.rows if r["status"] == "done"), key=lambda r: r["metric"], default=None)
    print(f"sweep folder: {out} ({len(result.rows)} points: {result.ran} run now, {result.reused} kept)")
    if best is not None:
        what = " ".join(f"{f}={plain(best[f])}" for f in (*plan.swept, "seed"))
        print(f"best point by {args.metric}: {what}: {best['metric']:.4f} length units/s ({best['run_dir']})")
    if failed:
        print(f"{len(failed)} point(s) failed (their rows hold the error): " +
              "; ".join(f"{r['point']}: {r['error']}" for r in failed[:3]))
    print("wrote:")
    for f in result.files:
        print(f"  {f}")
    return 1 if failed else 0
