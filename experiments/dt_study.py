"""The dt study: how far the scored rollout's centre-of-mass path moves when the step shrinks.

    python experiments/dt_study.py [--out results/dt] [--quick] [--dtypes float32,float64]

For six gaits — the ``lee2009`` preset, a hand-made travelling wave (tent weights forming a
sine, each muscle lagging the one before by ``2π/3``), the permeable-body muscle gaits
``docs/data/permeable_gaits/default_seed0.json`` and ``robust_seed1.json``, the permeable-body
travelling wave ``docs/data/permeable_gaits/wave_flat_seed1.json`` and the shipped
``docs/controllers/slope02_wave_seed1.json`` (all on the permeable body they were found on,
where the study was made) — the scored rollout
(:func:`snakejax.engine.evaluate.evaluate_trajectory`: the evaluation's own step loop, the
original's objective) is recorded at every step and read every 10 ms at dt = 2 ms (the
earlier default), 1 ms, 0.5 ms (``snakejax.DEFAULT_DT``, chosen by this study), 0.25 ms and
0.125 ms, and each centre-of-mass path ``p(t) = com(t) − com(0)`` (3D,
:func:`snakejax.center_of_mass`) is compared over the first 1 s and the first 3 s (both inside
the first march) with the dt = 0.25 ms path (``comparison = "dt_vs_quarter_ms"``, the issue's
criterion) and with the dt = 0.125 ms path (``"dt_vs_finest"``: a first-order error measured
against a reference only 2× finer reads half its size, so the finer reference checks the
verdict):

* ``max_err`` / ``rms_err`` — max / RMS over the recorded times ``t ≤ H`` of
  ``|p_dt(t) − p_ref(t)|``, in length units (= cube sides, the length unit);
* ``travelled`` — the distance the reference's COM travelled over ``[0, H]``: the length of
  its path (3D, sampled every 10 ms); ``net_displacement`` is ``|p_ref(H)|`` (the COM also
  rises and falls as the body folds, so the net displacement can be near zero);
* ``rel_max`` / ``rel_rms`` — the two errors divided by ``travelled``: the issue's criterion
  "1-s centre-of-mass paths within 5 % of dt = 0.25 ms" is read as ``rel_max <= 0.05``
  (``within_5pct``); ``max_err_sides`` / ``within_5pct_side`` give the same error in cube
  sides (``spec.side``), the other reading.

Each precision is compared against its own references; ``f32_vs_f64`` rows compare the two
precisions at the same dt.  The full rollout's score at each dt is recorded too (one chaotic
draw each; it is context, not the criterion).

``--quick`` (smoke test): lee2009 and the travelling wave, float32, dt = 2, 1, 0.5 ms
(reference 0.5 ms) on the short objective, horizons 0.25 s and 0.5 s.

Writes ``dt_study.csv`` (one row per gait × precision × dt × horizon), ``dt_scores.csv`` (the
score per gait × precision × dt), ``dt_study.png`` (relative error against dt),
``dt_paths.png`` (the COM advance over the first 3 s at every dt) and ``summary.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import subprocess
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from common import ROOT, objective_config, setup_jax, write_csv  # noqa: E402

DTS = (0.002, 0.001, 0.0005, 0.00025, 0.000125)
QUARTER_MS = 0.00025
QUICK_DTS = (0.002, 0.001, 0.0005)
HORIZONS = (1.0, 3.0)
QUICK_HORIZONS = (0.25, 0.5)
FRAME_DT = 0.01
TOLERANCE = 0.05
GAITS = ("lee2009", "travelling-wave", "default_seed0", "robust_seed1", "wave_flat_seed1", "slope02_wave_seed1")
QUICK_GAITS = ("lee2009", "travelling-wave")
COLUMNS = ("gait", "dtype", "dt", "reference_dt", "horizon", "comparison", "max_err", "rms_err", "travelled",
           "net_displacement", "rel_max", "rel_rms", "within_5pct", "max_err_sides", "rms_err_sides", "within_5pct_side")
SCORE_COLUMNS = ("gait", "dtype", "dt", "score", "speed", "distance", "time", "completed", "fell", "blew_up", "seconds")


def travelling_wave(layout, amplitude: float = 25.0, period: float = 0.7, lag: float = 2 * math.pi / 3):
    """Tent weights sampling a sine: muscle k's node j is ``½ + (amplitude/A)·sin(2π j/N − k·lag)``
    (torque ``amplitude·sin(2π t/T − k·lag)`` at the nodes, linear between), period ``period`` s."""
    import numpy as np

    N, M = layout.n_nodes, layout.n_muscles
    j, k = np.meshgrid(np.arange(N), np.arange(M))
    w = 0.5 + amplitude / layout.amplitude * np.sin(2 * np.pi * j / N - k * lag)
    return np.concatenate([w.reshape(-1), [period]])


def gait_params(name):
    """(flat parameters, layout, spec) of one of :data:`GAITS`."""
    from snakejax import ControllerLayout, WormSpec, resolve_controller

    if name == "travelling-wave":
        layout = ControllerLayout()
        return travelling_wave(layout), layout, WormSpec()
    if name == "lee2009":
        saved = resolve_controller(name)
    else:  # a shipped file, or one of the permeable-body gaits kept as data
        path = ROOT / "docs" / "controllers" / f"{name}.json"
        if not path.is_file():
            path = ROOT / "docs" / "data" / "permeable_gaits" / f"{name}.json"
        saved = resolve_controller(str(path))
    return saved.params, saved.layout, saved.spec


def com_path(name, dt, dtype, config):
    """(times, COM displacement (T, 3), outcome record, seconds) of the scored rollout at ``dt``."""
    import jax
    import numpy as np

    from snakejax import center_of_mass
    from snakejax.engine.evaluate import evaluate_trajectory

    params, layout, spec = gait_params(name)
    t0 = time.perf_counter()
    # Recorded at every step: dt is an input of the compiled rollout, the recording stride is
    # not, so one compile serves every dt (a stride of FRAME_DT / dt would compile four).
    system, outcome, states = evaluate_trajectory(params, frame_dt=dt, dt=dt, config=config, layout=layout,
                                                  spec=spec, dtype=dtype)
    k = int(round(FRAME_DT / dt))
    states = jax.tree_util.tree_map(lambda x: x[..., ::k], states)
    com = np.asarray(center_of_mass(system, states), np.float64).T  # (T, 3)
    seconds = time.perf_counter() - t0
    rec = {k: (float(getattr(outcome, k)) if k not in ("completed", "fell", "blew_up") else bool(getattr(outcome, k)))
           for k in ("score", "speed", "distance", "time", "completed", "fell", "blew_up")}
    return np.asarray(states.time, np.float64), com - com[0], rec, seconds, spec.side


def compare(t, p, t_ref, p_ref, horizon, side=1.0):
    """max / RMS of |p − p_ref| over the common recorded times t ≤ horizon, against the length
    of the reference path over [0, horizon] and against the cube side."""
    import numpy as np

    n = int(np.searchsorted(t_ref, horizon + 1e-6, side="right"))
    if len(t) < n or not np.allclose(t[:n], t_ref[:n], atol=1e-6):
        raise AssertionError("the recorded times of the two rollouts differ")
    d = np.linalg.norm(p[:n] - p_ref[:n], axis=1)
    travelled = float(np.linalg.norm(np.diff(p_ref[:n], axis=0), axis=1).sum())
    mx, rms = float(d.max()), float(np.sqrt(np.mean(d**2)))
    return dict(max_err=mx, rms_err=rms, travelled=travelled, net_displacement=float(np.linalg.norm(p_ref[n - 1])),
                rel_max=mx / travelled, rel_rms=rms / travelled, max_err_sides=mx / side, rms_err_sides=rms / side,
                within_5pct=mx / travelled <= TOLERANCE, within_5pct_side=mx / side <= TOLERANCE)


def plot_errors(rows, gaits, horizons, path):
    import matplotlib.pyplot as plt

    from snakejax import DEFAULT_DT

    fig, axes = plt.subplots(1, len(gaits), figsize=(4.2 * len(gaits), 3.8), squeeze=False, sharey=True)
    for ax, gait in zip(axes[0], gaits, strict=True):
        for h, color in zip(horizons, ("C0", "C3"), strict=False):
            for dtype, style in (("float32", "o-"), ("float64", "s--")):
                r = sorted((x for x in rows if x["gait"] == gait and x["horizon"] == h and x["dtype"] == dtype
                            and x["comparison"] == "dt_vs_finest"), key=lambda x: x["dt"])
                if r:
                    ax.loglog([x["dt"] * 1e3 for x in r], [max(x["rel_max"], 1e-9) for x in r], style, color=color,
                              ms=4, label=f"{h:g} s, {dtype}")
        ax.axhline(TOLERANCE, color="0.5", ls=":", lw=1, label="5 %")
        ax.axvline(DEFAULT_DT * 1e3, color="0.3", ls="--", lw=1, label="default dt")
        steps = sorted({x["dt"] * 1e3 for x in rows if x["comparison"] == "dt_vs_finest"})
        ax.set_xticks(steps, [f"{s:g}" for s in steps])
        ax.minorticks_off()
        ax.set_xlabel("dt (ms)")
        ax.set_title(gait, fontsize=10)
        ax.grid(alpha=0.3, which="both")
    axes[0][0].set_ylabel("max |COM path − finest-dt path| / path length")
    axes[0][-1].legend(fontsize=7)
    fig.suptitle("centre-of-mass path error of the scored rollout against the finest dt", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_paths(paths, gaits, dts, horizon, path):
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(gaits), figsize=(4.2 * len(gaits), 3.6), squeeze=False)
    cmap = plt.get_cmap("viridis")
    for ax, gait in zip(axes[0], gaits, strict=True):
        for i, dt in enumerate(dts):
            if (gait, "float32", dt) not in paths:
                continue
            t, p = paths[(gait, "float32", dt)]
            m = t <= horizon + 1e-6
            ax.plot(t[m], p[m, 0], color=cmap(i / max(len(dts) - 1, 1)), lw=1.2, label=f"dt = {dt * 1e3:g} ms")
        ax.set_xlabel("time (s)")
        ax.set_title(gait, fontsize=10)
        ax.grid(alpha=0.3)
        ax.set_xlim(0, horizon)
        ax.set_ylim(*np.array(ax.get_ylim()))
    axes[0][0].set_ylabel("COM advance along x (length units)")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"COM advance over the first {horizon:g} s (first march), float32", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/dt", help="output folder (default results/dt)")
    p.add_argument("--quick", action="store_true", help="smoke test: 2 gaits, 3 steps, the short objective")
    p.add_argument("--dtypes", default=None, help="comma-separated precisions (default float32,float64; quick float32)")
    args = p.parse_args(argv)
    dtypes = (args.dtypes or ("float32" if args.quick else "float32,float64")).split(",")
    for d in dtypes:
        if d not in ("float32", "float64"):
            raise SystemExit(f"--dtypes: expected float32 and/or float64, got {d!r}")
    setup_jax(x64="float64" in dtypes)
    import jax

    from snakejax import DEFAULT_DT

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    gaits = QUICK_GAITS if args.quick else GAITS
    dts = QUICK_DTS if args.quick else DTS
    horizons = QUICK_HORIZONS if args.quick else HORIZONS
    assert DEFAULT_DT in dts
    config = objective_config(args.quick)
    ref_dt = dts[-1]
    t_start = time.perf_counter()
    paths, scores, rows = {}, [], []
    for gait in gaits:
        for dtype in dtypes:
            for dt in dts:
                t, pth, rec, sec, side = com_path(gait, dt, dtype, config)
                paths[(gait, dtype, dt)] = (t, pth)
                scores.append(dict(gait=gait, dtype=dtype, dt=dt, seconds=round(sec, 2), **rec))
                print(f"{gait:16s} {dtype} dt {dt * 1e3:5.2f} ms  score {rec['score']:+.3f}  ({sec:.1f} s)", flush=True)
            for dt in dts[:-1]:
                for h in horizons:
                    c = compare(*paths[(gait, dtype, dt)], *paths[(gait, dtype, ref_dt)], h, side)
                    rows.append(dict(gait=gait, dtype=dtype, dt=dt, reference_dt=ref_dt, horizon=h,
                                     comparison="dt_vs_finest", **c))
                    if QUARTER_MS in dts and dt > QUARTER_MS:
                        c = compare(*paths[(gait, dtype, dt)], *paths[(gait, dtype, QUARTER_MS)], h, side)
                        rows.append(dict(gait=gait, dtype=dtype, dt=dt, reference_dt=QUARTER_MS, horizon=h,
                                         comparison="dt_vs_quarter_ms", **c))
        if {"float32", "float64"} <= set(dtypes):
            for dt in dts:
                for h in horizons:
                    c = compare(*paths[(gait, "float32", dt)], *paths[(gait, "float64", dt)], h, side)
                    rows.append(dict(gait=gait, dtype="float32", dt=dt, reference_dt=dt, horizon=h,
                                     comparison="f32_vs_f64", **c))
    wall = time.perf_counter() - t_start
    write_csv(rows, out / "dt_study.csv", COLUMNS)
    write_csv(scores, out / "dt_scores.csv", SCORE_COLUMNS)
    plot_errors(rows, gaits, horizons, out / "dt_study.png")
    plot_paths(paths, gaits, dts, horizons[-1], out / "dt_paths.png")
    passes, passes_side = {}, {}
    for comparison in sorted({r["comparison"] for r in rows if r["comparison"] != "f32_vs_f64"}):
        for dtype in dtypes:
            for dt in dts[:-1]:
                for h in horizons:
                    sel = [r for r in rows if r["comparison"] == comparison and r["dtype"] == dtype
                           and r["dt"] == dt and r["horizon"] == h]
                    if not sel:
                        continue
                    key = f"{comparison} {dtype} dt={dt * 1e3:g}ms horizon={h:g}s"
                    passes[key] = sorted(r["gait"] for r in sel if r["within_5pct"])
                    passes_side[key] = sorted(r["gait"] for r in sel if r["within_5pct_side"])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT)
    info = dict(
        mode="quick" if args.quick else "full",
        gaits=list(gaits), dts=list(dts), reference_dt=ref_dt, default_dt=DEFAULT_DT, horizons=list(horizons),
        dtypes=dtypes,
        frame_dt=FRAME_DT, tolerance=TOLERANCE,
        criterion="within_5pct: max over recorded t <= horizon of |com path - finest-dt com path| (3D) <= 5 % of the "
                  "length of the finest-dt com path over [0, horizon]; within_5pct_side: the same max <= 5 % of the cube side",
        objective=dict(march_time=config.gait.march_time, max_pause=config.gait.max_pause, n_cycles=config.n_cycles),
        within_5pct=passes,
        within_5pct_side=passes_side,
        wall_seconds=round(wall, 1),
        commit=commit.stdout.strip() or None,
        jax=jax.__version__,
        kernel_disabled=__import__("os").environ.get("SNAKEJAX_KERNEL") == "0",
    )
    (out / "summary.json").write_text(json.dumps(info, indent=2) + "\n")
    print(f"\n{'gait':16s} {'dtype':8s} {'dt ms':>6s} " + " ".join(f"{'max/path ' + format(h, 'g') + ' s':>15s} {'max/side':>9s}"
                                                         for h in horizons))
    for gait in gaits:
        for dtype in dtypes:
            for dt in dts[:-1]:
                cells = [next(r for r in rows if r["gait"] == gait and r["dtype"] == dtype and r["dt"] == dt
                              and r["horizon"] == h and r["comparison"] == "dt_vs_finest") for h in horizons]
                print(f"{gait:16s} {dtype:8s} {dt * 1e3:6.2f} " + " ".join(
                    f"{100 * c['rel_max']:13.2f} % {100 * c['max_err_sides']:7.2f} %" for c in cells))
    print(f"wrote {out / 'dt_study.csv'}, {out / 'dt_scores.csv'}, dt_study.png, dt_paths.png, summary.json "
          f"({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
