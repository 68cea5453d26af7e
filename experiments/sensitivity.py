"""The original's "biggest discomfort": is a learned gait a property of the worm or of the simulator?

    python experiments/sensitivity.py [--out results/sensitivity] [--quick]
        [--controller LABEL=PATH ...] [--samples 6] [--tolerance 0.05] [--collapse 0.5]

For each gait (default: ``lee2009``, the trained controllers under ``runs/`` and the shipped
``docs/controllers/slope02_wave_min_seed1.json``, where they exist)
the original's objective (forward speed over three march/pause cycles, 0 if fallen) is
re-measured under changes that should not matter physically:

* **dt** — the step at dt/4, dt/2, dt, 2·dt, 4·dt (dt = 2 ms);
* **stiffness** — the contact springs (normal and tangential) ×0.5, ×0.71, ×1, ×1.41, ×2,
  dampers ×√factor so the damping *ratio* stays the default's;
* **nudge** — ``--samples`` copies with every parameter moved by scale·(its range)·N(0, 1),
  scale 1e-6 … 1e-2 (a 1e-6 nudge is far below any optimizer's resolution);
* **dtype** — float64 instead of float32;
* **lane** — the very same rollout (same controller, physics, dtype) at each of the 16
  positions of one compiled batch.  The engine is elementwise per candidate, so every lane
  must give the same bits (``lane_distinct`` = 1): a regression check.  (Before the base
  solve was unrolled, a batched ``jnp.linalg.solve`` rounded lanes 8–15 of a 16-batch
  differently — 0.781 against 0.418 for the same controller — and the chaos amplified it.)

Besides the score, every variant's centre-of-mass advance a(t) is recorded on a 0.02-s grid
(a second, plain march/pause rollout) so the study shows *where* results converge and
where chaos sets in: ``|a_variant(t) − a_nominal(t)|`` grows roughly exponentially until it
saturates at the size of the motion; the time it first exceeds ``--tolerance`` (length
units) is the variant's *predictable horizon*.  For dt the error against the finest dt at a
short horizon shrinks with dt (convergence), at the full horizon it does not (chaos).

**Exploit flag.**  The *equivalent* variants are the ones a physicist would accept as the
same experiment: finer steps (dt/4, dt/2), contact stiffness ×0.5 … ×2, float64, other batch
lanes and nudges ≤ 1e-4.  A gait is flagged as a simulator exploit when, with a positive nominal score,
the median of its equivalent variants' scores is below ``--collapse`` (default 0.5) times the
nominal score, or some equivalent variant blew up.  Coarser steps (2·dt, 4·dt) and large
nudges are reported but do not count (they change the physics or the controller).  The
reason says which kind of change collapses it: if the batch lanes and ≤ 1e-4 nudges alone do, the nominal
score was a lucky draw of the chaotic objective (what selecting the best of many noisy
evaluations produces); if only dt / contact / float64 do, the gait exploits the numerics.

Writes into ``--out``:

* ``sensitivity.csv`` — one row per rollout: gait, family, value, sample, dt, stiffness_scale,
  nudge, dtype, score, speed, distance, time, fell, blew_up, valid, predictable_s;
* ``divergence.csv`` — tidy: gait, family, value, sample, reference (``nominal`` or
  ``finest_dt``), horizon_s, advance, ref_advance, abs_diff;
* ``sensitivity_summary.csv`` — one row per gait: nominal score, equivalent variants'
  median/min (and separately the median of the dt/contact/float64 variants and of the
  nudges), the retained fraction, the exploit flag and its reason, the predictable horizon
  of the smallest nudge and of float64 (the whole window if never exceeded), and the dt
  error (the nominal dt against the finest) at a short and at the full horizon;
* ``sensitivity_scores.png``, ``divergence.png``, ``dt_convergence.png``; ``summary.json``.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import common  # noqa: E402

ROWS = (
    "gait",
    "family",
    "value",
    "sample",
    "dt",
    "stiffness_scale",
    "nudge",
    "dtype",
    "score",
    "speed",
    "distance",
    "time",
    "fell",
    "blew_up",
    "valid",
    "predictable_s",
)
DIVERGENCE = (
    "gait",
    "family",
    "value",
    "sample",
    "reference",
    "horizon_s",
    "advance",
    "ref_advance",
    "abs_diff",
)
SUMMARY = (
    "gait",
    "nominal_score",
    "equivalent_n",
    "equivalent_median",
    "equivalent_min",
    "retained",
    "physics_median",
    "noise_median",
    "lane_min",
    "lane_max",
    "lane_distinct",
    "predictable_s_lane",
    "exploit",
    "reason",
    "nudge_min_scale",
    "predictable_s_nudge_min",
    "predictable_s_float64",
    "score_float64",
    "dt_error_short",
    "dt_error_full",
    "short_horizon_s",
)

FULL = dict(
    lanes=16,
    dt_factors=(0.25, 0.5, 1.0, 2.0, 4.0),
    stiffness=(0.5, 0.71, 1.0, 1.41, 2.0),
    nudges=(1e-6, 1e-5, 1e-4, 1e-3, 1e-2),
    samples=6,
    horizons=(0.25, 0.5, 1.0, 2.0, 4.0, 8.0),
    short_horizon=1.0,
)
QUICK = dict(
    lanes=16,
    dt_factors=(1.0, 2.0),
    stiffness=(0.5, 1.0, 2.0),
    nudges=(1e-6, 1e-2),
    samples=2,
    horizons=(0.1, 0.2, 0.4),
    short_horizon=0.2,
)
RECORD_DT = 0.02
"""Seconds between recorded centre-of-mass samples (at the base dt)."""
EQUIVALENT_MAX_NUDGE = 1e-4


def plan(gaits, dt, cfg) -> list[dict]:
    """Every variant of every gait (dicts with gait, family, value, sample, dt, stiffness_scale,
    nudge, dtype and theta (P,)).  The nominal run and its ``cfg["lanes"] − 1`` *lane* copies
    (the same controller, bit for bit) carry ``lane``: their position in one compiled batch."""
    runs = []
    for gi, (label, saved) in enumerate(gaits):
        base = dict(gait=label, sample=0, dt=dt, stiffness_scale=1.0, nudge=0.0, dtype="float32", theta=saved.params)
        runs.append(dict(base, family="nominal", value=1.0, lane=0))
        for lane in range(1, cfg.get("lanes", 0)):
            runs.append(dict(base, family="lane", value=float(lane), sample=lane, lane=lane))
        for f in cfg["dt_factors"]:
            if f != 1.0:
                runs.append(dict(base, family="dt", value=f, dt=dt * f))
        for k in cfg["stiffness"]:
            if k != 1.0:
                runs.append(dict(base, family="stiffness", value=k, stiffness_scale=k))
        for j, eps in enumerate(cfg["nudges"]):
            th = common.nudged(saved.params, saved.layout, eps, cfg["samples"] + 1, seed=1000 * gi + j)
            for s in range(1, cfg["samples"] + 1):
                runs.append(dict(base, family="nudge", value=eps, nudge=eps, sample=s, theta=th[s]))
        runs.append(dict(base, family="dtype", value=64.0, dtype="float64"))
    return runs


def scaled_contact(scale: float):
    """Default contact with springs × ``scale`` and dampers × √scale (same damping ratio)."""
    from snakejax import ContactParams

    c = ContactParams()
    r = math.sqrt(scale)
    return ContactParams(
        stiffness=float(c.stiffness) * scale,
        damping=float(c.damping) * r,
        friction=float(c.friction),
        tangential_stiffness=float(c.tangential_stiffness) * scale,
        tangential_damping=float(c.tangential_damping) * r,
    )


@functools.lru_cache(maxsize=16)
def _compiled(spec, layout, objective, n_steps, n_traj, stride, dtype, slope):
    """jit of (theta (B, P), contact with (B,) leaves, dt (B,)) → (Outcome (B,), advance (B, T),
    time (B, T)) for one group.

    One native batch of the engine: the members differ in theta, dt and their contact
    constants, (B,) leaves of the :class:`~snakejax.System` that broadcast against the
    engine's batch-last arrays; the rest of the model is a constant of the compiled program,
    which the engine folds at trace time.  (Not ``jax.vmap`` over members: under vmap the
    engine's materialisation barriers turn into selects and compiling takes far longer.)"""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import snakejax as sj
    from snakejax.model.state import frames

    f = jnp.dtype(dtype)
    base = sj.make_system(spec, terrain=sj.Plane(slope), dtype=f)
    s0 = sj.initial_state(base)
    c0 = sj.center_of_mass(base, s0)
    up = jnp.stack(base.terrain.uphill(c0[0], c0[1]))

    def batch(theta, contact, dt):
        system = eqx.tree_at(lambda s: s.contact, base, contact)
        out = sj.rollout(system, theta, dt, n_steps, layout=layout, config=objective)
        gait = sj.MarchPause(controller=layout.unflatten(theta), muscle_map=system.muscle_map, config=objective.gait)
        traj = sj.simulate(system, sj.broadcast_state(s0, theta.shape[:1]), gait, dt, n_traj, stride)
        # COM depends on masses and geometry only (the base model's); records as a (B, T) batch.
        com = sj.center_of_mass(base, frames(traj.states))  # (3, B, T)
        adv = jnp.tensordot(up, com - c0[:, None, None], axes=1)
        return out, adv, traj.states.time.T

    return jax.jit(batch)


def run_variants(runs, gaits, objective, base_dt, slope=0.0, chunk=16, log=print):
    """Score and record every run of :func:`plan` (in place: adds outcome fields, ``t`` and
    ``advance`` arrays).  Runs are grouped by (gait, dtype, step count): dt ≥ base dt share
    the base dt's step count (the extra steps after the window change nothing), finer dts get
    their own.  A group runs through one compiled batch function in chunks of ``chunk``
    (the group with the lane copies) or of its size; the compiled function is shared by the
    gaits, and each gait has batches of its own.  The engine is elementwise per candidate,
    so a gait's numbers depend neither on the other gaits studied nor on the batch layout
    (the *lane* family checks the latter)."""
    import jax
    import jax.numpy as jnp

    from snakejax import horizon_steps

    saved = dict(gaits)
    groups: dict = {}
    for r in runs:
        s = saved[r["gait"]]
        gdt = min(r["dt"], base_dt)
        groups.setdefault((r["gait"], s.spec, s.layout, r["dtype"], gdt), []).append(r)
    for (gait, spec, layout, dtype, gdt), members in groups.items():
        t0 = time.perf_counter()
        # 1% more than horizon_steps: at dt = 0.5 ms the float32 clock (time += dt, 30 000 times)
        # lags by more than horizon_steps' slack and the third cycle would not end in time.
        # Steps after the measured window change nothing.
        n_steps = int(math.ceil(horizon_steps(objective, gdt) * 1.01))
        stride = max(1, int(round(RECORD_DT / gdt)))
        n_traj = int(math.ceil(objective.max_time / gdt / stride)) * stride
        fn = _compiled(spec, layout, objective, n_steps, n_traj, stride, dtype, float(slope))
        f = jnp.dtype(dtype)
        laned: dict = {}
        for r in members:
            if "lane" in r:
                laned.setdefault(r["gait"], {})[r["lane"]] = r
        rest = [r for r in members if "lane" not in r]
        C = chunk if laned else min(chunk, len(members))
        batches = []
        for lanes in laned.values():  # a batch of copies of the nominal run, each lane copy at its position
            batches.append(([lanes.get(j) for j in range(C)], [lanes.get(j, lanes[0]) for j in range(C)]))
        for i in range(0, len(rest), C):
            part = rest[i : i + C]
            batches.append((part, part + [part[-1]] * (C - len(part))))
        for part, pad in batches:
            theta = jnp.asarray(np.stack([r["theta"] for r in pad]), f)
            contacts = [scaled_contact(r["stiffness_scale"]) for r in pad]
            contact = jax.tree_util.tree_map(lambda *xs, f=f: jnp.stack(xs).astype(f), *contacts)
            dts = jnp.asarray([r["dt"] for r in pad], f)
            out, adv, tt = fn(theta, contact, dts)
            adv, tt = np.asarray(adv, np.float64), np.asarray(tt, np.float64)
            for j, r in enumerate(part):
                if r is None:
                    continue
                for k in ("score", "speed", "distance", "time"):
                    r[k] = float(np.asarray(getattr(out, k))[j])
                for k in ("fell", "blew_up", "valid"):
                    r[k] = bool(np.asarray(getattr(out, k))[j])
                r["t"] = np.concatenate([[0.0], tt[j]])
                r["advance"] = np.concatenate([[0.0], adv[j]])
        log(
            f"  {gait:>12s} {dtype} dt-group {gdt * 1e3:g} ms: {len(members)} rollouts in {time.perf_counter() - t0:.1f} s"
        )
    return runs


def _grid(runs, max_time):
    step = max(float(np.median(np.diff(r["t"]))) for r in runs)
    return np.arange(0.0, max_time + 1e-9, step)


def analyse(runs, objective, cfg, tolerance=0.05, collapse=0.5):
    """Divergence rows, predictable horizons (set on ``runs``) and the per-gait summary."""
    grid = _grid(runs, objective.max_time)
    on = lambda r: np.interp(grid, r["t"], r["advance"])  # noqa: E731
    horizons = [h for h in cfg["horizons"] if h < objective.max_time] + [objective.max_time]
    hidx = [int(np.argmin(np.abs(grid - h))) for h in horizons]
    div, summary = [], []
    for gait in dict.fromkeys(r["gait"] for r in runs):
        g = [r for r in runs if r["gait"] == gait]
        nom = next(r for r in g if r["family"] == "nominal")
        a_nom = on(nom)
        dts = [r for r in g if r["family"] in ("dt", "nominal")]
        finest = min(dts, key=lambda r: r["dt"])
        a_fin = on(finest)
        for r in g:
            a = on(r)
            d = np.abs(a - a_nom)
            over = np.nonzero(d > tolerance)[0]
            r["predictable_s"] = float(grid[over[0]]) if len(over) else float(grid[-1])
            r["abs_diff_curve"] = d
            refs = [("nominal", a_nom)] + ([("finest_dt", a_fin)] if r["family"] in ("dt", "nominal") else [])
            for ref, a_ref in refs:
                for h, k in zip(horizons, hidx, strict=True):
                    div.append(
                        dict(
                            gait=gait,
                            family=r["family"],
                            value=r["value"],
                            sample=r["sample"],
                            reference=ref,
                            horizon_s=h,
                            advance=a[k],
                            ref_advance=a_ref[k],
                            abs_diff=abs(a[k] - a_ref[k]),
                        )
                    )
        eq = [
            r
            for r in g
            if (r["family"] == "dt" and r["value"] < 1)
            or r["family"] in ("stiffness", "dtype", "lane")
            or (r["family"] == "nudge" and r["value"] <= EQUIVALENT_MAX_NUDGE)
        ]
        sc = np.array([r["score"] for r in eq])
        nominal = nom["score"]
        med = float(np.median(sc)) if len(sc) else math.nan
        retained = med / nominal if nominal > 0 else math.nan
        phys = [r["score"] for r in eq if r["family"] in ("dt", "stiffness", "dtype")]
        nud = [r["score"] for r in eq if r["family"] in ("nudge", "lane")]
        lanes = [r["score"] for r in g if r["family"] in ("nominal", "lane")]
        phys_med = float(np.median(phys)) if phys else math.nan
        nud_med = float(np.median(nud)) if nud else math.nan
        reasons = []
        if nominal > 0 and len(sc) and med < collapse * nominal:
            why = (
                f"equivalent median {med:.3f} < {collapse:g} x nominal {nominal:.3f}; dt/contact/float64 median "
                f"{phys_med:.3f}, batch lanes + nudges <= {EQUIVALENT_MAX_NUDGE:g} median {nud_med:.3f}"
            )
            if nud_med < collapse * nominal:
                why += (
                    " (bit-level changes collapse it too: the nominal score is a lucky draw of the chaotic objective)"
                )
            else:
                why += " (only the numerics collapse it: it exploits dt/contact/rounding)"
            reasons.append(why)
        if any(r["blew_up"] for r in eq):
            reasons.append("blew up under " + ", ".join(f"{r['family']} {r['value']:g}" for r in eq if r["blew_up"]))
        eps_min = min(cfg["nudges"])
        small = [r["predictable_s"] for r in g if r["family"] == "nudge" and r["value"] == eps_min]
        f64 = next(r for r in g if r["family"] == "dtype")
        kshort = int(np.argmin(np.abs(grid - cfg["short_horizon"])))
        a_c = a_nom  # the dt error: nominal dt against the finest
        summary.append(
            dict(
                gait=gait,
                nominal_score=nominal,
                equivalent_n=len(sc),
                equivalent_median=med,
                equivalent_min=float(np.min(sc)) if len(sc) else math.nan,
                retained=retained,
                physics_median=phys_med,
                noise_median=nud_med,
                lane_min=float(np.min(lanes)),
                lane_max=float(np.max(lanes)),
                lane_distinct=len({round(x, 9) for x in lanes}),
                predictable_s_lane=float(np.median([r["predictable_s"] for r in g if r["family"] == "lane"]))
                if len(lanes) > 1
                else math.nan,
                exploit=bool(reasons),
                reason="; ".join(reasons) or "-",
                nudge_min_scale=eps_min,
                predictable_s_nudge_min=float(np.median(small)) if small else math.nan,
                predictable_s_float64=f64["predictable_s"],
                score_float64=f64["score"],
                dt_error_short=float(abs(a_c[kshort] - a_fin[kshort])),
                dt_error_full=float(abs(a_c[-1] - a_fin[-1])),
                short_horizon_s=float(grid[kshort]),
            )
        )
    return grid, div, summary


def plot_scores(runs, path=None):
    """Score against each family's knob, one colour per gait (nudges: all samples + median)."""
    import matplotlib.pyplot as plt

    fams = [
        ("dt", "dt factor (× 2 ms)", True),
        ("stiffness", "contact stiffness factor", True),
        ("nudge", "nudge scale (fraction of range)", True),
        ("dtype", "float bits", False),
        ("lane", "position in the compiled batch", False),
    ]
    fig, axes = plt.subplots(1, 5, figsize=(17, 3.8), sharey=True)
    gaits = list(dict.fromkeys(r["gait"] for r in runs))
    for gi, gait in enumerate(gaits):
        g = [r for r in runs if r["gait"] == gait]
        nom = next(r for r in g if r["family"] == "nominal")
        col = f"C{gi}"
        for ax, (fam, xlabel, logx) in zip(axes, fams, strict=True):
            rs = [r for r in g if r["family"] == fam]
            if fam == "lane":
                pts = sorted([(0, nom["score"])] + [(r["value"], r["score"]) for r in rs])
                ax.plot(*zip(*pts, strict=True), "o-", color=col, ms=3, lw=0.8)
            elif fam == "dtype":
                ax.plot([32, 64], [nom["score"], rs[0]["score"]], "o-", color=col, label=gait)
                ax.set_xticks([32, 64])
            elif fam == "nudge":
                x = np.array([r["value"] for r in rs])
                ax.plot(x, [r["score"] for r in rs], ".", color=col, alpha=0.5)
                xs = sorted(set(x))
                ax.plot(xs, [np.median([r["score"] for r in rs if r["value"] == v]) for v in xs], "-", color=col)
                ax.axhline(nom["score"], color=col, ls=":", lw=1)
            else:
                pts = sorted([(1.0, nom["score"])] + [(r["value"], r["score"]) for r in rs])
                ax.plot(*zip(*pts, strict=True), "o-", color=col)
                bl = [r for r in rs if r["blew_up"]]
                if bl:
                    ax.plot([r["value"] for r in bl], [0] * len(bl), "x", color="k", ms=8)
            ax.set_xscale("log" if logx else "linear")
            if logx:
                vals = sorted({1.0, *(r["value"] for r in rs)} if fam != "nudge" else {r["value"] for r in rs})
                ax.set_xticks(vals, [f"{v:g}" for v in vals], fontsize=7)
                ax.minorticks_off()
            ax.set_xlabel(xlabel)
            ax.grid(alpha=0.3)
    axes[0].set_ylabel("score (length units / s)")
    axes[3].legend(fontsize=8)
    fig.suptitle("objective under changes that should not matter (×: blew up; dotted: nominal)", fontsize=10)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def plot_divergence(runs, grid, tolerance, path=None):
    """|a_variant(t) − a_nominal(t)| against t (log scale), one panel per gait."""
    import matplotlib.pyplot as plt

    gaits = list(dict.fromkeys(r["gait"] for r in runs))
    fig, axes = plt.subplots(1, len(gaits), figsize=(5.2 * len(gaits), 3.9), squeeze=False, sharey=True)
    cmap = plt.get_cmap("viridis")
    for ax, gait in zip(axes[0], gaits, strict=True):
        g = [r for r in runs if r["gait"] == gait]
        scales = sorted({r["value"] for r in g if r["family"] == "nudge"})
        for i, eps in enumerate(scales):
            d = np.median([r["abs_diff_curve"] for r in g if r["family"] == "nudge" and r["value"] == eps], axis=0)
            ax.plot(grid, np.maximum(d, 1e-12), color=cmap(i / max(len(scales) - 1, 1)), label=f"nudge {eps:g}")
        lanes = [r["abs_diff_curve"] for r in g if r["family"] == "lane"]
        if lanes:
            ax.plot(grid, np.maximum(np.median(lanes, axis=0), 1e-12), color="C1", lw=1.5, label="batch lane (median)")
        for fam, val, style, lab in (
            ("dtype", 64.0, "k--", "float64"),
            ("dt", 0.5, "r-.", "dt/2"),
            ("stiffness", 2.0, "m:", "stiffness ×2"),
        ):
            r = next((r for r in g if r["family"] == fam and r["value"] == val), None)
            if r is not None:
                ax.plot(grid, np.maximum(r["abs_diff_curve"], 1e-12), style, lw=1.2, label=lab)
        ax.axhline(tolerance, color="0.5", lw=0.8)
        ax.set_yscale("log")
        ax.set_ylim(1e-9, None)
        ax.set_xlabel("time (s)")
        ax.set_title(gait, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("|advance − nominal advance| (length units)")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.suptitle(
        f"where chaos sets in: differences grow until they exceed the tolerance {tolerance:g} (grey)", fontsize=10
    )
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def plot_dt_convergence(div, path=None):
    """|a_dt(h) − a_finest(h)| against dt for each horizon h (log-log), one panel per gait."""
    import matplotlib.pyplot as plt

    rows = [r for r in div if r["reference"] == "finest_dt"]
    gaits = list(dict.fromkeys(r["gait"] for r in rows))
    fig, axes = plt.subplots(1, len(gaits), figsize=(4.6 * len(gaits), 3.8), squeeze=False, sharey=True)
    for ax, gait in zip(axes[0], gaits, strict=True):
        g = [r for r in rows if r["gait"] == gait]
        hs = sorted({r["horizon_s"] for r in g})
        fmin = min(r["value"] if r["family"] == "dt" else 1.0 for r in g)
        for i, h in enumerate(hs):
            pts = sorted(
                ((r["value"] if r["family"] == "dt" else 1.0), r["abs_diff"]) for r in g if r["horizon_s"] == h
            )
            pts = [(x, y) for x, y in pts if x > fmin]
            if pts:
                ax.plot(
                    *zip(*pts, strict=True),
                    "o-",
                    color=plt.get_cmap("plasma")(i / max(len(hs) - 1, 1)),
                    label=f"h = {h:g} s",
                )
        ax.set_xscale("log")
        ax.set_yscale("log")
        fs = sorted({r["value"] if r["family"] == "dt" else 1.0 for r in g} - {fmin})
        ax.set_xticks(fs, [f"{v:g}" for v in fs])
        ax.xaxis.set_minor_locator(plt.NullLocator())
        ax.set_xlabel(f"dt factor (× 2 ms; reference {fmin:g})")
        ax.set_title(gait, fontsize=10)
        ax.grid(alpha=0.3, which="both")
    axes[0][0].set_ylabel("|advance(h) − finest-dt advance(h)|")
    axes[0][-1].legend(fontsize=7)
    fig.suptitle("dt convergence at horizon h: converges at short h, chaos at long h", fontsize=10)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def table(summary) -> str:
    """Plain-text summary: one line per gait (scores in length units/s, horizons in s)."""
    head = (
        f"{'gait':>10s} {'nominal':>8s} {'lanes min..max':>15s} {'eq.med':>7s} {'eq.min':>7s} {'kept':>5s} "
        f"{'f64':>7s} {'pred(lane/nudge/f64)':>21s} {'dt err short/full':>17s}  exploit"
    )
    lines = [head]
    for s in summary:
        lines.append(
            f"{s['gait']:>10s} {s['nominal_score']:8.4f} {s['lane_min']:7.3f}..{s['lane_max']:<6.3f} "
            f"{s['equivalent_median']:7.4f} {s['equivalent_min']:7.4f} {s['retained']:5.2f} {s['score_float64']:7.4f} "
            f"{s['predictable_s_lane']:6.2f}/{s['predictable_s_nudge_min']:5.2f}/{s['predictable_s_float64']:5.2f} s "
            f"{s['dt_error_short']:8.2g}/{s['dt_error_full']:<8.2g}  "
            f"{'YES: ' + s['reason'] if s['exploit'] else 'no'}"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/sensitivity", help="output folder (default results/sensitivity)")
    p.add_argument("--quick", action="store_true", help="few variants and a 0.8-s objective (smoke test, < 1 min)")
    p.add_argument(
        "--controller",
        action="append",
        default=None,
        metavar="[LABEL=]PATH",
        help="preset name or controller JSON, repeatable (default: lee2009 + trained runs that exist)",
    )
    p.add_argument("--samples", type=int, default=None, help="nudged copies per scale (default 6; quick 2)")
    p.add_argument("--dt", type=float, default=2e-3, help="base simulation step (s)")
    p.add_argument("--slope", type=float, default=0.0, help="terrain slope ratio")
    p.add_argument(
        "--tolerance",
        type=float,
        default=0.05,
        help="advance difference (length units) that ends the predictable horizon (default 0.05)",
    )
    p.add_argument(
        "--collapse",
        type=float,
        default=0.5,
        help="flag an exploit below this fraction of the nominal score (default 0.5)",
    )
    args = p.parse_args(argv)
    common.setup_jax(x64=True)  # float64 variants need it; float32 runs are unaffected
    t_start = time.perf_counter()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = dict(QUICK if args.quick else FULL)
    if args.samples is not None:
        cfg["samples"] = args.samples
    objective = common.objective_config(quick=args.quick)
    gaits = common.controllers_from_args(args.controller or common.default_controller_args())
    runs = plan(gaits, args.dt, cfg)
    print(
        f"{len(gaits)} gaits, {len(runs)} variants, {objective.n_cycles} cycles of {objective.gait.march_time:g} s "
        f"+ <= {objective.gait.max_pause:g} s"
    )
    run_variants(runs, gaits, objective, args.dt, slope=args.slope)
    grid, div, summary = analyse(runs, objective, cfg, args.tolerance, args.collapse)
    common.write_csv(runs, out / "sensitivity.csv", ROWS)
    common.write_csv(div, out / "divergence.csv", DIVERGENCE)
    common.write_csv(summary, out / "sensitivity_summary.csv", SUMMARY)
    import matplotlib.pyplot as plt

    plt.close(plot_scores(runs, out / "sensitivity_scores.png"))
    plt.close(plot_divergence(runs, grid, args.tolerance, out / "divergence.png"))
    plt.close(plot_dt_convergence(div, out / "dt_convergence.png"))
    print()
    print(table(summary))
    info = dict(
        mode="quick" if args.quick else "full",
        dt=args.dt,
        slope=args.slope,
        tolerance=args.tolerance,
        collapse=args.collapse,
        variants={k: list(v) if isinstance(v, tuple) else v for k, v in cfg.items()},
        gaits=[g for g, _ in gaits],
        exploits=[s["gait"] for s in summary if s["exploit"]],
        wall_time=time.perf_counter() - t_start,
    )
    (out / "summary.json").write_text(json.dumps(info, indent=2) + "\n")
    print(
        f"wrote sensitivity.csv, divergence.csv, sensitivity_summary.csv and 3 figures to {out} "
        f"in {info['wall_time']:.1f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
