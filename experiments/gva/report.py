"""Statistics, provenance, tables, figures and the verdict of the study.

Everything here reads the run's summary (the content of ``results.json``), so
``--report-only`` re-draws a finished run without simulating:

* :func:`iqm`, :func:`bootstrap_ci` — interquartile mean and percentile bootstrap intervals;
* :func:`provenance` — the git commit (``git rev-parse HEAD`` at run time), whether the
  working tree was dirty, and the engine; recorded in every table;
* :func:`write_csv`, :func:`write_markdown` — ``results.csv`` and ``results.md`` (one row per
  method);
* ``figure_*`` — learning curves against steps and wall-clock, gradient variance against
  horizon, chaos slices, estimator cosines;
* :func:`write_verdict` — ``verdict.md``; :func:`write_outputs` — all of them.
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
import time

from . import ROOT
from .methods import FAMILIES
from .settings import Settings

ENGINES = {
    "jax": "snakejax one engine (snakejax.physics: batch-last, each ledger chunk one native batch)",
    "kernel": "snakejax one engine (the fused CPU kernel generated from snakejax.physics, every ledger call one batch)",
}
"""What ran the rollouts, by :attr:`snakejax.search.ledger.Ledger.engine` (the two earlier
engines, reference and SoA, are gone)."""
ENGINE = ENGINES["jax"]

PROVENANCE_COLUMNS = ("commit", "dirty", "engine")
"""Provenance columns appended to every row of the tables."""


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


# -- provenance ----------------------------------------------------------------------------------


def _git(*args):
    try:
        proc = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stdout if proc.returncode == 0 else None


def provenance() -> dict:
    """Where the numbers come from, read now (call it when the run starts): ``commit``
    (``git rev-parse HEAD``, ``"unknown"`` outside a git checkout), ``dirty`` (``git status
    --porcelain`` lists any change, untracked files included; None if unknown),
    ``dirty_files`` (how many), ``engine`` (:data:`ENGINE`, until the ledger says which of
    :data:`ENGINES` ran) and the snakejax version."""
    import snakejax

    head = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain")
    changed = [line for line in (status or "").splitlines() if line.strip()]
    return dict(
        commit=head.strip() if head else "unknown",
        dirty=bool(changed) if status is not None else None,
        dirty_files=len(changed) if status is not None else None,
        engine=ENGINE,
        snakejax=snakejax.__version__,
    )


def provenance_line(prov: dict | None) -> str:
    """One sentence for the markdown files."""
    if not prov:
        return "Provenance: not recorded (a results.json from before the one engine)."
    dirty = {True: f"dirty tree: {prov.get('dirty_files')} changed or untracked files", False: "clean tree",
             None: "tree state unknown"}[prov.get("dirty")]
    return f"Provenance: commit `{prov['commit']}` ({dirty}); rollouts on the {prov['engine']}."


def add_provenance_columns(rows, prov: dict | None):
    """Append :data:`PROVENANCE_COLUMNS` to every row (in place; nothing without ``prov``)."""
    for r in rows:
        for k in PROVENANCE_COLUMNS:
            if prov:
                r[k] = prov.get(k, "")


# -- tables ----------------------------------------------------------------------------------------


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



MARKDOWN_COLUMNS = (
    ("method", "method", "{}"),
    ("family", "family", "{}"),
    ("iqm", "IQM", "{:.3f}"),
    ("iqm_ci_low", "IQM 95% low", "{:.3f}"),
    ("iqm_ci_high", "IQM 95% high", "{:.3f}"),
    ("median", "median", "{:.3f}"),
    ("returned_score_median", "returned (median)", "{:.3f}"),
    ("original_score_iqm", "original objective IQM", "{:.3f}"),
    ("steps_charged_median", "steps charged (median)", "{:,.0f}"),
    ("wall_seconds_per_run_median", "s per run (median)", "{:.2f}"),
    ("config", "configuration", "`{}`"),
)


def write_markdown(out, summary):
    """``results.md``: the ranking table (by IQM) with its provenance and budget."""
    rows = sorted(summary["methods"], key=lambda r: -r["iqm"])
    cols = [c for c in MARKDOWN_COLUMNS if any(c[0] in r for r in rows)]

    def cell(r, key, fmt):
        v = r.get(key, "")
        if isinstance(v, float) and not math.isfinite(v):
            return "–"
        try:
            return fmt.format(v)
        except (ValueError, TypeError):
            return str(v)

    st = summary["settings"]
    lines = [
        "# Gradients vs annealing: results",
        "",
        provenance_line(summary.get("provenance")),
        "",
        f"Budget {summary['budget_steps']:,.0f} simulated steps per run ({st['budget']:g} rollouts of "
        f"{summary['n_steps']} steps), {st['seeds']} test seeds, a gradient charged "
        f"{summary['gradient_factor']:.2f} forward passes; IQM and median of the best score within budget "
        "(length/s), bootstrap 95% intervals.",
        "",
        "| " + " | ".join(c[1] for c in cols) + " |",
        "|" + "|".join("---" if c[2] in ("{}", "`{}`") else "---:" for c in cols) + "|",
    ]
    lines += ["| " + " | ".join(cell(r, k, f) for k, _, f in cols) + " |" for r in rows]
    if summary.get("errors"):
        lines += ["", "Failed: " + "; ".join(f"{k}: {v}" for k, v in summary["errors"].items())]
    (out / "results.md").write_text("\n".join(lines) + "\n")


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
    settings = Settings.from_summary(summary["settings"])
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
        f"Reproduce: `{cmd}` ({seconds / 60:.1f} min on {summary.get('machine', {}).get('cpus', os.cpu_count())} "
        f"CPU cores{', quick mode: the numbers are a smoke test' if settings.quick else ''}).",
        "",
        provenance_line(summary.get("provenance")),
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
        "Files: results.csv, results.md, results.json, learning_curves_steps.png, learning_curves_wall.png, "
        "gradient_variance_horizon.png, chaos_slices.png, estimator_cosine.png.",
        "",
    ]
    (out / "verdict.md").write_text("\n".join(lines))



# -- everything ------------------------------------------------------------------------------------

WALL_LABEL = "wall-clock per run (machine-seconds: a batch's elapsed time / its starts)"


def write_figures(out, summary):
    """Every figure of the summary (the diagnostics' only where they ran)."""
    import matplotlib

    matplotlib.use("Agg")
    rows, curves = summary["methods"], summary["curves"]
    figure_curves(rows, curves, out, "steps", "simulated steps charged", "learning_curves_steps.png")
    figure_curves(rows, curves, out, "time", WALL_LABEL, "learning_curves_wall.png")
    if summary["horizon"]["cases"]:
        figure_variance(summary["horizon"], out)
        figure_slices(summary["slices"], out)
        figure_cosine(summary["estimator_cosine"], out)


def write_tables(out, summary):
    """``results.csv`` (with the provenance columns), ``results.md`` and ``results.json``."""
    add_provenance_columns(summary["methods"], summary.get("provenance"))
    write_csv(out, summary["methods"])
    write_markdown(out, summary)
    (out / "results.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")


def write_outputs(out, summary):
    """Tables, figures and ``verdict.md`` of a finished run."""
    write_tables(out, summary)
    write_figures(out, summary)
    write_verdict(out, summary)


def report_only(out, add_transfer: bool = False) -> int:
    """Figures, ``results.md`` and the verdict from an existing ``results.json`` (optionally
    adding the transfer scores on the original's objective, which needs simulation, and then
    rewriting ``results.csv`` / ``results.json``).  The provenance stays that of the run that
    produced the numbers."""
    summary = json.loads((out / "results.json").read_text())
    if add_transfer:
        import jax

        import snakejax as sj

        from .diagnostics import transfer_scores

        jax.config.update("jax_enable_x64", True)
        st = summary["settings"]
        spec = sj.WormSpec(n_segments=st["segments"], n_muscles=min(3, st["segments"] - 1))
        layout = sj.ControllerLayout(n_muscles=spec.n_muscles)
        t0 = time.perf_counter()
        summary["transfer_objective"] = transfer_scores(
            summary["per_seed"], spec, layout, st["quick"], st["dt"],
            lambda m: print(f"[{time.perf_counter() - t0:7.1f} s] {m}", file=sys.stderr, flush=True))
        add_transfer_columns(summary["methods"], summary["per_seed"])
        write_tables(out, summary)
    else:
        write_markdown(out, summary)
    write_figures(out, summary)
    write_verdict(out, summary)
    print(f"re-drew {out}/ from results.json", file=sys.stderr)
    return 0
