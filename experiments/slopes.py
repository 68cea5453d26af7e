"""The original's robustness study: how far does each gait get on slopes from −0.1 to 0.3?

    python experiments/slopes.py [--out results/slopes] [--quick]
        [--controller LABEL=PATH ...] [--slopes -0.1:0.3:0.05] [--nudges 8]
        [--train-robust [--robust-out runs/slope-robust] [--train-slopes 0,0.1,0.2]
                        [--aggregate mean|min] [--population 32] [--iterations 12] [--cooling 0.9]]

Every controller (default: the ``lee2009`` preset, the flat-trained best
``runs/default/best_controller.json``, the slope-trained best
``runs/slope-robust/best_controller.json`` and the shipped slope gait
``docs/controllers/slope02_wave_min_seed1.json``, each where it exists) is scored with the
original's objective (forward speed of the centre of mass *along the slope*, over three
march/pause cycles; 0 if the worm fell) on planes of slope ratio s (rise per unit run; the
worm starts lying on the plane, facing uphill).

The rollouts are chaotic over the 15-s window: a 1e-6 nudge of the weights moves a score by
±0.1–0.2 length/s.  So each (controller, slope) is scored for the controller itself *and*
``--nudges − 1`` copies nudged by ``--nudge-scale`` (default 1e-6 of each parameter's
range); the figure shows the unperturbed score (markers) and the spread of the copies
(band: min–max), which is the error bar any single number carries.

``--train-robust`` first trains the slope-robust controller: :func:`snakejax.train.train`
with ``extra_slopes``, i.e. every candidate is scored on all ``--train-slopes`` in one batched
evaluation per slope and ranked by their mean (``--aggregate mean``) or worst case
(``min``).  The run folder (``--robust-out``) resumes if interrupted and is reused if
finished; the result joins the study as ``slope``.

Writes into ``--out``:

* ``slopes.csv`` — tidy, one row per rollout: controller, slope, member (0 = the controller
  itself), nudge_scale, score, speed, distance, time, max_roll_deg, fell, blew_up, valid;
* ``slopes_summary.csv`` — one row per (controller, slope): the unperturbed score and speed,
  the copies' mean / std / min / max speed, and the fraction that fell;
* ``advance_vs_slope.png`` — speed along the slope against slope ratio per controller;
* ``summary.json`` — settings, controllers and wall time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import common  # noqa: E402

ROWS = (
    "controller",
    "slope",
    "member",
    "nudge_scale",
    "score",
    "speed",
    "distance",
    "time",
    "max_roll_deg",
    "fell",
    "blew_up",
    "valid",
)
SUMMARY = (
    "controller",
    "slope",
    "score",
    "speed",
    "members",
    "speed_mean",
    "speed_std",
    "speed_min",
    "speed_max",
    "score_mean",
    "fell_fraction",
    "invalid_fraction",
)
DEFAULT_SLOPES = "-0.1:0.3:0.05"
QUICK_SLOPES = "-0.1,0.1,0.3"


def slope_rows(
    controllers, slopes, objective, dt=2e-3, nudges=8, nudge_scale=1e-6, dtype="float32", seed=0, log=print
) -> list[dict]:
    """Score every controller and its nudged copies on every slope.

    Args:
        controllers: list of ``(label, SavedController)``.
        slopes: slope ratios.
        objective: :class:`~snakejax.ObjectiveConfig`.
        dt: step (s).
        nudges: members per (controller, slope): the controller and ``nudges − 1`` copies
            (see :func:`common.nudged`; the same copies on every slope).
        nudge_scale: nudge std as a fraction of each parameter's range.

    Returns:
        Tidy rows (see ``ROWS``); speeds in length units/s, distances in length units.
    """
    from snakejax import evaluate

    rows = []
    for ci, (label, saved) in enumerate(controllers):
        thetas = common.nudged(saved.params, saved.layout, nudge_scale, max(1, nudges), seed=seed + ci)
        for s in slopes:
            t0 = time.perf_counter()
            out = evaluate(
                thetas, spec=saved.spec, layout=saved.layout, slope=float(s), dt=dt, config=objective, dtype=dtype
            )
            o = {
                k: np.atleast_1d(np.asarray(getattr(out, k), np.float64))
                for k in ("score", "speed", "distance", "time", "max_roll")
            }
            fell, blew, valid = (np.atleast_1d(np.asarray(x)) for x in (out.fell, out.blew_up, out.valid))
            for m in range(len(thetas)):
                rows.append(
                    dict(
                        controller=label,
                        slope=float(s),
                        member=m,
                        nudge_scale=nudge_scale if m else 0.0,
                        score=o["score"][m],
                        speed=o["speed"][m],
                        distance=o["distance"][m],
                        time=o["time"][m],
                        max_roll_deg=float(np.degrees(o["max_roll"][m])),
                        fell=bool(fell[m]),
                        blew_up=bool(blew[m]),
                        valid=bool(valid[m]),
                    )
                )
            log(
                f"  {label:>10s}  slope {s:+.3f}: score {o['score'][0]:+.4f}  copies' speed "
                f"{np.nanmean(o['speed']):+.4f} ± {np.nanstd(o['speed']):.4f}  ({time.perf_counter() - t0:.1f} s)"
            )
    return rows


def summarize(rows) -> list[dict]:
    """One row per (controller, slope) from :func:`slope_rows` rows (see ``SUMMARY``)."""
    out = []
    keys = list(dict.fromkeys((r["controller"], r["slope"]) for r in rows))
    for c, s in keys:
        g = [r for r in rows if r["controller"] == c and r["slope"] == s]
        base = next(r for r in g if r["member"] == 0)
        sp = np.array([r["speed"] for r in g], float)
        ok = np.isfinite(sp)
        out.append(
            dict(
                controller=c,
                slope=s,
                score=base["score"],
                speed=base["speed"],
                members=len(g),
                speed_mean=float(np.mean(sp[ok])) if ok.any() else np.nan,
                speed_std=float(np.std(sp[ok])) if ok.any() else np.nan,
                speed_min=float(np.min(sp[ok])) if ok.any() else np.nan,
                speed_max=float(np.max(sp[ok])) if ok.any() else np.nan,
                score_mean=float(np.mean([r["score"] for r in g])),
                fell_fraction=float(np.mean([r["fell"] for r in g])),
                invalid_fraction=float(np.mean([not r["valid"] for r in g])),
            )
        )
    return out


def plot_advance(summary, path=None, title=None):
    """Speed along the slope vs slope ratio: unperturbed (markers; × where it fell) and the
    nudged copies' min–max band, one colour per controller.  Returns the figure."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.8, 4.2))
    for i, c in enumerate(dict.fromkeys(r["controller"] for r in summary)):
        g = sorted((r for r in summary if r["controller"] == c), key=lambda r: r["slope"])
        s = np.array([r["slope"] for r in g])
        col = f"C{i}"
        ax.fill_between(s, [r["speed_min"] for r in g], [r["speed_max"] for r in g], color=col, alpha=0.18, lw=0)
        ax.plot(s, [r["speed_mean"] for r in g], color=col, lw=1, ls="--")
        ax.plot(s, [r["speed"] for r in g], "o-", color=col, lw=1.8, ms=4, label=c)
        fell = np.array([r["fell_fraction"] > 0.5 for r in g])
        if fell.any():
            ax.plot(s[fell], np.array([r["speed"] for r in g])[fell], "x", color="k", ms=8, mew=1.5)
    ax.axhline(0.0, color="0.3", lw=0.8)
    ax.axvline(0.2, color="0.6", lw=0.8, ls=":")
    ax.set_xlabel("slope ratio (rise / run)")
    ax.set_ylabel("speed along the slope (length units / s)")
    ax.set_title(
        title or "advance vs slope (band: min–max over nudged copies; dashed: their mean; ×: fell)", fontsize=9
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig


def train_robust(
    out,
    slopes,
    aggregate="mean",
    population=32,
    iterations=12,
    seed=0,
    dt=2e-3,
    timing=None,
    cooling=0.9,
    neighbour_scale=0.05,
    figures=True,
    log=print,
    replicas=4,
    rescore=16,
    body="permeable",
) -> pathlib.Path:
    """Train (or resume, or reuse) the slope-robust controller in run folder ``out``.

    Calls :func:`snakejax.train.train` with ``slope=slopes[0]``, ``extra_slopes=slopes[1:]``.
    ``cooling`` defaults to 0.9 rather than the original's 0.99: over a dozen iterations 0.99
    keeps the restart probability r near 0.9, i.e. nearly pure random search.  ``replicas`` and
    ``rescore`` are ``snakejax train``'s (the expected-speed objective, re-scored on fresh copies);
    ``body`` the worm's (the study's data were measured on the permeable body at dt = 2 ms).
    Returns the path of its ``best_controller.json``.

    Raises:
        SystemExit: ``out`` holds a run with other settings.
    """
    from snakejax.train import TrainConfig, train

    timing = dict(common.FULL_TIMING if timing is None else timing)
    cfg = TrainConfig(
        body=body,
        population=population,
        iterations=iterations,
        seed=seed,
        slope=float(slopes[0]),
        extra_slopes=tuple(float(s) for s in slopes[1:]),
        aggregate=aggregate,
        dt=dt,
        cooling=cooling,
        neighbour_scale=neighbour_scale,
        replicas=replicas,
        rescore=rescore,
        **timing,
    )
    out = pathlib.Path(out)
    best = out / "best_controller.json"
    if (out / "checkpoint.npz").exists():
        have = TrainConfig.from_json(out / "config.json")
        if have != cfg:
            diff = {k: (v, getattr(cfg, k)) for k, v in dataclasses.asdict(have).items() if getattr(cfg, k) != v}
            raise SystemExit(f"{out} holds a run with other settings {diff} (have, asked); choose --robust-out")
        if best.exists() and len(common.read_csv(out / "history.csv")) >= cfg.iterations:
            log(f"slope-robust run {out} is finished: reusing {best}")
            return best
        log(f"resuming slope-robust run {out}")
        train(cfg, out, resume=True, figures=figures)
    else:
        log(
            f"training slope-robust controller in {out}: slopes {list(cfg.slopes)} ({aggregate}), "
            f"{population} x {iterations} candidates"
        )
        train(cfg, out, figures=figures)
    return best


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/slopes", help="output folder (default results/slopes)")
    p.add_argument("--quick", action="store_true", help="tiny budget and a 0.8-s objective (smoke test, < 1 min)")
    p.add_argument(
        "--controller",
        action="append",
        default=None,
        metavar="[LABEL=]PATH",
        help="preset name or controller JSON, repeatable (default: lee2009 + trained runs that exist)",
    )
    p.add_argument("--slopes", default=None, help=f"slope ratios, a,b,c or start:stop:step (default {DEFAULT_SLOPES})")
    p.add_argument("--nudges", type=int, default=None, help="members per (controller, slope) (default 8; quick 2)")
    p.add_argument("--nudge-scale", type=float, default=1e-6, help="nudge std, fraction of each range (default 1e-6)")
    p.add_argument("--dt", type=float, default=2e-3, help="simulation step (s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train-robust", action="store_true", help="train (or resume/reuse) the slope-robust controller")
    p.add_argument("--robust-out", default=None, help="its run folder (default runs/slope-robust; quick: OUT/robust)")
    p.add_argument("--train-slopes", default="0,0.1,0.2", help="slopes it is trained on (default 0,0.1,0.2)")
    p.add_argument("--aggregate", choices=("mean", "min"), default="mean", help="mean or worst case over slopes")
    p.add_argument("--population", type=int, default=None, help="training candidates per iteration (default 32)")
    p.add_argument("--iterations", type=int, default=None, help="training iterations (default 12)")
    p.add_argument(
        "--robust-figures",
        action="store_true",
        help="also draw the training run's learning curve, gait and GIF (or: snakejax animate RUN/best_controller.json)",
    )
    p.add_argument("--cooling", type=float, default=0.9, help="training: r <- cooling * r per iteration (default 0.9)")
    p.add_argument("--neighbour-scale", type=float, default=0.05, help="training: neighbour std / range (default 0.05)")
    args = p.parse_args(argv)
    common.setup_jax()
    t_start = time.perf_counter()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    timing = common.QUICK_TIMING if args.quick else common.FULL_TIMING
    objective = common.objective_config(**timing)
    slopes = common.parse_floats(args.slopes or (QUICK_SLOPES if args.quick else DEFAULT_SLOPES), "--slopes")
    nudges = args.nudges if args.nudges is not None else (2 if args.quick else 8)
    items = list(args.controller) if args.controller else common.default_controller_args()

    robust_path = None
    if args.train_robust:
        robust_out = args.robust_out or (out / "robust" if args.quick else common.SLOPE_BEST.parent)
        robust_path = train_robust(
            robust_out,
            common.parse_floats(args.train_slopes, "--train-slopes"),
            args.aggregate,
            population=args.population or (4 if args.quick else 32),
            iterations=args.iterations or (2 if args.quick else 12),
            seed=args.seed,
            dt=args.dt,
            timing=timing,
            cooling=args.cooling,
            neighbour_scale=args.neighbour_scale,
            figures=args.robust_figures,
            replicas=1 if args.quick else 4,
            rescore=2 if args.quick else 16,
        )
        items = [i for i in items if not i.startswith("slope=")] + [f"slope={robust_path}"]
    controllers = common.controllers_from_args(items)
    print(
        f"{len(controllers)} controllers x {len(slopes)} slopes x {nudges} members, "
        f"{objective.n_cycles} cycles of {objective.gait.march_time:g} s + <= {objective.gait.max_pause:g} s"
    )
    rows = slope_rows(
        controllers, slopes, objective, dt=args.dt, nudges=nudges, nudge_scale=args.nudge_scale, seed=args.seed
    )
    summary = summarize(rows)
    common.write_csv(rows, out / "slopes.csv", ROWS)
    common.write_csv(summary, out / "slopes_summary.csv", SUMMARY)
    import matplotlib.pyplot as plt

    plt.close(plot_advance(summary, out / "advance_vs_slope.png"))
    print()
    print(table(summary))
    info = dict(
        mode="quick" if args.quick else "full",
        slopes=slopes,
        nudges=nudges,
        nudge_scale=args.nudge_scale,
        dt=args.dt,
        objective=dict(
            n_cycles=objective.n_cycles, march_time=objective.gait.march_time, max_pause=objective.gait.max_pause
        ),
        controllers={label: (str(s.name), s.params.tolist()) for label, s in controllers},
        robust_run=str(robust_path.parent) if robust_path else None,
        wall_time=time.perf_counter() - t_start,
    )
    (out / "summary.json").write_text(json.dumps(info, indent=2) + "\n")
    print(
        f"wrote slopes.csv, slopes_summary.csv, advance_vs_slope.png, summary.json to {out} "
        f"in {info['wall_time']:.1f} s"
    )
    return 0


def table(summary) -> str:
    """Plain-text table: one line per controller, score (and copies' mean speed) per slope."""
    slopes = sorted(dict.fromkeys(r["slope"] for r in summary))
    lines = [
        "speed along the slope, length/s: unperturbed [copies' mean ± std]; F = fell",
        f"{'slope':>10s} " + " ".join(f"{s:>+20.3f}" for s in slopes),
    ]
    for c in dict.fromkeys(r["controller"] for r in summary):
        cells = []
        for s in slopes:
            r = next(x for x in summary if x["controller"] == c and x["slope"] == s)
            f = "F" if r["fell_fraction"] > 0.5 else " "
            cells.append(f"{r['speed']:+.3f}{f}[{r['speed_mean']:+.3f}±{r['speed_std']:.3f}]".rjust(20))
        lines.append(f"{c:>10s} " + " ".join(cells))
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
