"""Bumpy ground, joints that turn and steering: the original's future work, measured.

    python experiments/terrain.py [--out results/terrain] [--quick]
        [--heights 0,0.02,0.05,0.1] [--fields 32] [--test-seed 1000]
        [--train-height 0.05] [--train-fields 4] [--population 32] [--iterations 20] [--replicas 1]
        [--heading-penalty 0]
        [--controller LABEL=PATH ...]

Three kinds of gait, each scored on bump fields (:class:`snakejax.Bumps`, width 0.5, density
0.5) of increasing height (default 0, 2, 5 and 10 % of the cube side) over ``--fields``
*unseen* seeded fields each (seeds ``--test-seed`` …; training uses seeds 0 … K−1):

* ``pitch`` — the shipped pitch-only gait (``docs/controllers/solid_default_seed0.json``, plain
  ``snakejax train`` on the solid body);
* ``pitch-yaw open`` — a worm with alternating pitch/yaw hinges (``WormSpec.pitch_yaw``),
  trained open loop on ``--train-fields`` bump fields of ``--train-height``;
* ``pitch-yaw steered`` — the same worm with heading feedback on its yaw muscles (gains
  learned), trained the same way.

The two pitch-yaw gaits are trained here with :func:`snakejax.train.train` (run folders under
``--out``/runs, resumed if interrupted, reused if finished) unless ``--controller`` names them.
Every rollout reports the forward advance along +x per unit time (the original's objective),
the lateral drift, the final heading error (the body's heading after three cycles minus +x)
and the pause bend (largest joint angle left when a pause ended).

Writes into ``--out``: ``terrain.csv`` (one row per rollout), ``terrain_summary.csv`` (per
gait and height: mean ± std of score, speed, |heading error|, drift; the fraction of fields
kept within 10° of the heading; the fraction of pauses that ended straight, within 10°),
``terrain.png`` (advance and heading kept against bump height) and ``summary.json``.
``--quick`` runs a tiny version (two heights, four fields, a two-iteration training) that
exercises every output.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import common  # noqa: E402

ROWS = ("gait", "height", "seed", "score", "speed", "distance", "lateral_drift", "heading_error_deg",
        "pause_bend_deg", "max_roll_deg", "fell", "blew_up")
SUMMARY = ("gait", "height", "fields", "score_mean", "score_std", "speed_mean", "speed_std", "abs_heading_deg_mean",
           "abs_heading_deg_std", "within_10deg", "drift_mean", "drift_std", "pause_straight", "fell", "blew_up")
from snakejax.model.terrain import BUMP_DENSITY as DENSITY  # noqa: E402
from snakejax.model.terrain import BUMP_WIDTH as WIDTH  # noqa: E402


def train_gaits(args, out: pathlib.Path) -> dict:
    """Train (or reuse) the open-loop and steered pitch-yaw gaits; returns label -> path."""
    from snakejax.train import TrainConfig, train

    paths = {}
    for label, steer in (("pitch-yaw open", False), ("pitch-yaw steered", True)):
        run = out / "runs" / ("steered" if steer else "open")
        best = run / "best_controller.json"
        if not best.exists():
            cfg = TrainConfig(
                population=args.population, iterations=args.iterations, seed=args.seed, joints="pitch-yaw",
                steer=steer, terrain="bumps", bump_height=args.train_height, bump_width=WIDTH,
                bump_density=DENSITY, terrains=args.train_fields, terrain_seed=0, replicas=args.replicas,
                heading_penalty=args.heading_penalty, dt=args.dt, body=args.body,
                **(dict(march_time=1.0, max_pause=0.5, n_cycles=1) if args.quick else {}),
            )
            resume = (run / "checkpoint.npz").exists()
            train(cfg if not resume else TrainConfig(), run, resume=resume, progress=False, figures=not args.quick)
        paths[label] = best
    return paths


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/terrain")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--heights", default=None, help="bump heights (length units), default 0,0.02,0.05,0.1")
    p.add_argument("--fields", type=int, default=None, help="unseen bump fields per height (default 32)")
    p.add_argument("--test-seed", type=int, default=1000)
    p.add_argument("--train-height", type=float, default=0.05)
    p.add_argument("--train-fields", type=int, default=None, help="bump fields per training candidate (default 4)")
    p.add_argument("--population", type=int, default=None)
    p.add_argument("--iterations", type=int, default=None)
    p.add_argument("--replicas", type=int, default=1)
    p.add_argument("--heading-penalty", type=float, default=0.0,
                   help="training score minus this x |final heading error| (length/s per rad; default 0)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--body", choices=("solid", "permeable"), default="permeable",
                   help="the worm's body (default permeable: the study's data were measured on it)")
    p.add_argument("--dt", type=float, default=None,
                   help="simulation step in s, of training and scoring (default: snakejax's, 0.5 ms)")
    p.add_argument("--controller", action="append", default=[], metavar="LABEL=PATH",
                   help="score this controller file too (or instead of training, with the labels below)")
    args = p.parse_args(argv)
    common.setup_jax()
    import snakejax as sj

    args.dt = sj.DEFAULT_DT if args.dt is None else args.dt

    q = args.quick
    heights = common.parse_floats(args.heights or ("0,0.05" if q else "0,0.02,0.05,0.1"), "--heights")
    if any(h < 0 for h in heights):
        raise SystemExit("--heights must be >= 0")
    n_fields = args.fields or (4 if q else 32)
    args.train_fields = args.train_fields or (2 if q else 4)
    args.population = args.population or (8 if q else 32)
    args.iterations = args.iterations or (2 if q else 20)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    gaits = {}
    shipped = pathlib.Path(__file__).resolve().parents[1] / "docs/controllers/solid_default_seed0.json"
    if shipped.exists():
        gaits["pitch (solid_default_seed0)"] = shipped
    given = dict(common.controllers_from_args(args.controller)) if args.controller else {}  # label -> SavedController
    if not {"pitch-yaw open", "pitch-yaw steered"} <= set(given):
        gaits.update(train_gaits(args, out))
    gaits.update(given)

    config = common.objective_config(quick=q)
    rows = []
    for label, path in gaits.items():
        saved = path if isinstance(path, sj.SavedController) else sj.load_controller(path)
        for h in heights:
            terrain = sj.Bumps(height=h, width=WIDTH, density=DENSITY, seed=args.test_seed)
            o = sj.evaluate(saved.params[None], spec=saved.spec, layout=saved.layout, config=config, terrain=terrain,
                            terrains=n_fields, dt=args.dt)
            leaves = {k: np.asarray(getattr(o, k))[0] for k in ("score", "speed", "distance", "lateral_drift",
                                                                 "heading_error", "pause_bend", "max_roll", "fell",
                                                                 "blew_up")}
            for k in range(n_fields):
                rows.append(dict(
                    gait=label, height=h, seed=args.test_seed + k, score=float(leaves["score"][k]),
                    speed=float(leaves["speed"][k]), distance=float(leaves["distance"][k]),
                    lateral_drift=float(leaves["lateral_drift"][k]),
                    heading_error_deg=math.degrees(float(leaves["heading_error"][k])),
                    pause_bend_deg=math.degrees(float(leaves["pause_bend"][k])),
                    max_roll_deg=math.degrees(float(leaves["max_roll"][k])), fell=bool(leaves["fell"][k]),
                    blew_up=bool(leaves["blew_up"][k]),
                ))
            print(f"{label:24s} height {h:5.3f}: score {np.mean(leaves['score']):+.3f}, |heading| "
                  f"{np.degrees(np.nanmean(np.abs(leaves['heading_error']))):5.1f} deg", flush=True)
    common.write_csv(rows, out / "terrain.csv", ROWS)
    summary = summarise(rows)
    common.write_csv(summary, out / "terrain_summary.csv", SUMMARY)
    figure(summary, heights, out / "terrain.png")
    info = dict(heights=heights, fields=n_fields, test_seed=args.test_seed, width=WIDTH, density=DENSITY,
                train_height=args.train_height, train_fields=args.train_fields, population=args.population,
                iterations=args.iterations, replicas=args.replicas, heading_penalty=args.heading_penalty, quick=q,
                dt=args.dt,
                gaits={k: (v.name if isinstance(v, sj.SavedController) else str(v)) for k, v in gaits.items()}, wall_s=time.perf_counter() - t_start,
                commit=_commit())
    (out / "summary.json").write_text(json.dumps(info, indent=2) + "\n")
    print(f"wrote {out / 'terrain_summary.csv'} and {out / 'terrain.png'}")
    return 0


def _commit() -> str | None:
    import subprocess

    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                       cwd=pathlib.Path(__file__).resolve().parent)
    return r.stdout.strip() or None


def summarise(rows: list[dict]) -> list[dict]:
    out = []
    for gait in dict.fromkeys(r["gait"] for r in rows):
        for h in dict.fromkeys(r["height"] for r in rows if r["gait"] == gait):
            rs = [r for r in rows if r["gait"] == gait and r["height"] == h]
            ok = [r for r in rs if not r["blew_up"]]
            col = lambda k, ok=ok: np.asarray([r[k] for r in ok], float)  # noqa: E731
            he = np.abs(col("heading_error_deg"))
            sc, sp, dr = col("score"), col("speed"), col("lateral_drift")
            stat = lambda x, f: float(f(x)) if x.size else float("nan")  # noqa: E731
            out.append(dict(
                gait=gait, height=h, fields=len(rs), score_mean=stat(sc, np.mean), score_std=stat(sc, np.std),
                speed_mean=stat(sp, np.mean), speed_std=stat(sp, np.std), abs_heading_deg_mean=stat(he, np.mean),
                abs_heading_deg_std=stat(he, np.std), within_10deg=stat(he <= 10.0, np.mean),
                drift_mean=stat(dr, np.mean), drift_std=stat(dr, np.std),
                pause_straight=stat(col("pause_bend_deg") <= 10.0, np.mean),
                fell=sum(r["fell"] for r in ok), blew_up=len(rs) - len(ok),
            ))
    return out


def figure(summary: list[dict], heights, path) -> None:
    import matplotlib.pyplot as plt

    fig, (a0, a1) = plt.subplots(1, 2, figsize=(11, 4))
    for i, gait in enumerate(dict.fromkeys(r["gait"] for r in summary)):
        rs = [r for r in summary if r["gait"] == gait]
        h = [r["height"] for r in rs]
        a0.errorbar(h, [r["score_mean"] for r in rs], yerr=[r["score_std"] for r in rs], marker="o", capsize=3,
                    color=f"C{i}", label=gait)
        a1.plot(h, [100 * r["within_10deg"] for r in rs], marker="o", color=f"C{i}", label=gait)
    a0.axhline(0.0, color="0.6", lw=0.8)
    a0.set_xlabel("bump height (length units; side = 1)")
    a0.set_ylabel("score: advance along +x / s (mean ± std over fields)")
    a1.set_xlabel("bump height (length units)")
    a1.set_ylabel("fields with |heading error| ≤ 10° (%)")
    a1.set_ylim(-5, 105)
    for a in (a0, a1):
        a.grid(alpha=0.3)
    a0.legend(fontsize=8)
    fig.suptitle("bumpy ground: advance and heading after three cycles, unseen fields")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
