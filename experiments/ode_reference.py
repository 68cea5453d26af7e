"""The original's engine as a second witness: the worm rebuilt in ODE, scored like snakejax.

    python experiments/ode_reference.py [--out results/ode] [--quick] [--nudges 15]
        [--nudge-scale 1e-6] [--nudge-seed 0] [--dts 0.05,0.01,0.002]
        [--controllers lee2009,docs/controllers/solid_default_seed0.json,...] [--no-snakejax]
        [--contact-erp 0.2 --contact-cfm 1e-5]

Every controller (default: the ``lee2009`` preset and every file in ``docs/controllers/``)
and ``--nudges`` nudged copies of it are scored in ODE (the Open Dynamics Engine the 2009
study used) at every ``--dts`` step, with and without ±90° joint stops; the same copies are
scored by snakejax (:func:`snakejax.evaluate`, its default settings: dt 2 ms, float32), so
the two engines sit side by side.  The copies are exactly ``snakejax evaluate --nudges K``'s:
``clip(θ + scale·(hi − lo)·N(0, 1), lo, hi)`` from ``numpy.random.default_rng(seed)``, the
same seed for every controller.

Units: the cube side is the length unit, the segment mass the mass unit, time in s;
torques in mass·length²/s²; scores (forward centre-of-mass speed) in length/s.

What is modelled in ODE (``experiments/ode_worm.c``, compiled at run time against libode
with the system C compiler and called through ctypes):

* 10 cubes of side 1 and mass 1 (``dMassSetBoxTotal``: inertia m a²/6, snakejax's), lying
  straight along +x with centres at x = i, z = ½ (snakejax's initial state);
* 9 hinges at the shared face centres (``WormSpec.hinge_height`` above), axis horizontal and
  perpendicular to the body; the sign is arranged so that ODE's angle and torque are
  snakejax's q and τ (positive pitches the child nose-down);
* joint torque ``muscle_map @ τ(t)`` of the tent-basis controller while marching (written in
  C, checked against snakejax's in the tests), the constant pause ``−40·sign(q)`` beyond
  0.05 rad, hard march/pause switching (march 3 s; the pause ends when every joint is
  within 0.05 rad and 0.2 rad/s, or after 2 s), plus the spec's viscous joint damping
  (0.05 torque·s/rad, applied explicitly);
* the score: centre-of-mass advance along +x over three march/pause cycles divided by their
  duration, 0 if any segment rolled past 60° (its local y axis tilted out of the ground
  plane) at any step of the window, or if the run blew up (a body velocity component
  ≥ 200 or non-finite) or did not finish its cycles in ``horizon_steps``;
* stops: ``dParamLoStop`` / ``dParamHiStop`` = ∓π/2 with ODE's default stop ERP/CFM, or no
  limit at all (snakejax always has its ±90° penalty limit);
* ground: an ODE plane, box–plane collision (up to 4 contacts per cube: the bottom corners
  when flat, as snakejax's 8-corner sampling), ``dContactApprox1`` friction with μ =
  ``ContactParams().friction`` = 1, and soft contact: the ERP/CFM that make each contact
  snakejax's spring–damper (k = 5000, c = 35.4 per point) at that step,
  ``ERP = h·k / (h·k + c)``, ``CFM = 1 / (h·k + c)`` (dt 0.05: 0.876, 3.5e-3; dt 0.01:
  0.586, 1.2e-2; dt 0.002: 0.220, 2.2e-2), or one fixed pair for every dt
  (``--contact-erp``, ``--contact-cfm``: a sensitivity check of that choice);
* world: gravity 9.81 along −z, ``dWorldStep`` (the big-matrix LCP stepper), default world
  ERP 0.2 and CFM 1e-10 (double precision), no auto-disable, no self-collision.

Also measured: the **anchor drift**, the largest distance between a hinge's anchor on its
two bodies (``dJointGetHingeAnchor`` vs ``dJointGetHingeAnchor2``) at any step of the run:
how far ODE's constraint error lets the chain come apart at that dt.

Writes into ``--out``:

* ``ode_reference.csv`` — one row per controller × dt × stops × copy (see ``ROWS``);
* ``ode_summary.csv`` — mean ± std per controller × dt × stops, with snakejax's mean ± std
  over the same copies (see ``SUMMARY``);
* ``summary.json`` — settings, controllers, the summary rows, provenance and wall time;
* ``ode_reference.png`` — ODE score mean ± std against dt per controller, with and without
  stops, snakejax's mean ± std as a band.

ODE is optional: without a C compiler or the ``libode-dev`` headers and library the script
exits with status 2 and one line naming what is missing.
"""

from __future__ import annotations

import argparse
import ctypes
import hashlib
import json
import math
import pathlib
import platform
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import common  # noqa: E402

SOURCE = pathlib.Path(__file__).resolve().with_name("ode_worm.c")
COMPILERS = ("cc", "gcc", "clang", "g++", "c++")
RESULT_FIELDS = ("score", "speed", "distance", "time", "max_roll", "fell", "blew_up", "completed",
                 "anchor_drift", "steps", "cycles")
"""The C driver's result vector, in order (enum R_* in ode_worm.c)."""

CONTACT_STIFFNESS, CONTACT_DAMPING = 5.0e3, 35.4
"""snakejax's default penalty contact per point (``ContactParams``), mapped to ODE's ERP/CFM."""

DEFAULT_DTS = "0.05,0.01,0.002"
QUICK_DTS = "0.05,0.01"
ROWS = ("controller", "dt", "stops", "copy", "score", "speed", "distance", "time", "max_roll_deg", "fell",
        "blew_up", "completed", "anchor_drift", "snakejax_score", "snakejax_fell")
SUMMARY = ("controller", "dt", "stops", "copies", "ode_mean", "ode_std", "ode_min", "ode_max", "ode_fell",
           "ode_blew_up", "ode_incomplete", "anchor_drift_max", "anchor_drift_median", "snakejax_dt",
           "snakejax_mean", "snakejax_std", "snakejax_fell", "snakejax_blew_up")


class OdeUnavailable(RuntimeError):
    """ODE cannot be used here; the message is one line naming what is missing."""


# -- the C driver --------------------------------------------------------------------------


class WormConfig(ctypes.Structure):
    """Mirror of ``WormConfig`` in ode_worm.c (every field a double, same order)."""

    _fields_ = [(n, ctypes.c_double) for n in (
        "n_segments", "n_muscles", "n_nodes", "n_cycles", "stops", "max_steps",
        "side", "mass", "hinge_height", "amplitude", "dt", "march_time", "max_pause", "pause_torque",
        "straight_tol", "still_tol", "joint_limit", "joint_damping", "mu", "contact_erp", "contact_cfm",
        "gravity", "roll_threshold", "blowup_speed")]


_LIB = None


def _compiler() -> str | None:
    return next((shutil.which(c) for c in COMPILERS if shutil.which(c)), None)


def _compile(cc: str, target: pathlib.Path) -> None:
    """Build the driver into ``target``; :class:`OdeUnavailable` naming the missing piece."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_suffix(f".{id(target)}.tmp")
    lang = ["-x", "c++"] if cc.endswith("++") else []
    cmd = [cc, "-O2", "-shared", "-fPIC", *lang, str(SOURCE), "-o", str(tmp), "-lode", "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        err = r.stderr
        if "ode/ode.h" in err:
            raise OdeUnavailable("ODE headers not found (ode/ode.h): install libode-dev (apt-get install libode-dev)")
        if "-lode" in err or "cannot find" in err:
            raise OdeUnavailable("ODE library not found (libode.so): install libode-dev (apt-get install libode-dev)")
        raise OdeUnavailable(f"compiling {SOURCE.name} with {cc} failed: {err.strip().splitlines()[-1] if err else r.returncode}")
    tmp.replace(target)


def load_driver():
    """The compiled driver (ctypes library), built once per source version and cached in the
    temp folder.  Raises :class:`OdeUnavailable` without a compiler or libode-dev."""
    global _LIB
    if _LIB is not None:
        return _LIB
    cc = _compiler()
    if cc is None:
        raise OdeUnavailable(f"no C compiler found (tried {', '.join(COMPILERS)}); needed to build the ODE driver")
    digest = hashlib.sha256(SOURCE.read_bytes()).hexdigest()[:16]
    target = pathlib.Path(tempfile.gettempdir()) / "snakejax-ode" / f"ode_worm_{digest}.so"
    if not target.exists():
        _compile(cc, target)
    try:
        lib = ctypes.CDLL(str(target))
    except OSError as e:
        raise OdeUnavailable(f"cannot load the ODE driver ({e}); is libode installed (libode-dev)?") from None
    dbl = ctypes.POINTER(ctypes.c_double)
    lib.worm_run.argtypes = [ctypes.POINTER(WormConfig), dbl, dbl, ctypes.c_double, dbl, dbl, dbl, ctypes.c_int]
    lib.worm_run.restype = ctypes.c_int
    lib.worm_muscle_torques.argtypes = [dbl, ctypes.c_int, ctypes.c_int, ctypes.c_double, ctypes.c_double,
                                        ctypes.c_double, dbl]
    lib.worm_muscle_torques.restype = None
    if lib.worm_n_result() != len(RESULT_FIELDS) or lib.worm_config_size() != ctypes.sizeof(WormConfig):
        raise OdeUnavailable("the ODE driver's layout does not match ode_reference.py (stale build?)")
    _LIB = lib
    return lib


def ode_unavailable() -> str | None:
    """None if ODE can be used here, else the one-line reason."""
    try:
        load_driver()
    except OdeUnavailable as e:
        return str(e)
    return None


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


# -- one rollout ---------------------------------------------------------------------------


def contact_erp_cfm(dt: float, k: float = CONTACT_STIFFNESS, c: float = CONTACT_DAMPING) -> tuple[float, float]:
    """ODE soft-contact ERP and CFM equal to a spring k and damper c per contact at step dt."""
    return dt * k / (dt * k + c), 1.0 / (dt * k + c)


def check_spec(spec, layout) -> None:
    """The ODE rebuild covers the original's worm: pitch hinges only, a tent profile per
    muscle (not the travelling-wave family), no steering muscles."""
    if any(tuple(a) != (0.0, 1.0, 0.0) for a in spec.joint_axes) or layout.n_steer or layout.wave:
        raise ValueError("ode_reference: only pitch-only worms with a tent profile per muscle and no steering "
                         "can be rebuilt in ODE")


def worm_config(spec, layout, objective, dt: float, stops: bool, friction: float = 1.0, contact=None) -> WormConfig:
    """The driver's settings for ``spec`` and ``objective`` at step ``dt`` (s); ``contact``:
    ``(erp, cfm)`` for every dt instead of :func:`contact_erp_cfm`'s snakejax-equivalent ones."""
    from snakejax.task.objective import horizon_steps

    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be positive and finite, got {dt!r}")
    erp, cfm = contact_erp_cfm(dt) if contact is None else contact
    g = objective.gait
    return WormConfig(
        n_segments=spec.n_segments, n_muscles=spec.n_muscles, n_nodes=layout.n_nodes, n_cycles=objective.n_cycles,
        stops=float(stops), max_steps=horizon_steps(objective, dt), side=spec.side, mass=spec.mass,
        hinge_height=spec.hinge_height, amplitude=layout.amplitude, dt=dt, march_time=g.march_time,
        max_pause=g.max_pause, pause_torque=g.pause_torque, straight_tol=g.straight_tol, still_tol=g.still_tol,
        joint_limit=spec.joint_limit, joint_damping=spec.joint_damping, mu=friction, contact_erp=erp,
        contact_cfm=cfm, gravity=9.81, roll_threshold=objective.roll_threshold, blowup_speed=200.0)


def ode_rollout(theta, spec, layout, config: WormConfig, log_steps: int = 0) -> dict:
    """Score one flat controller ``theta`` (n_params,) in ODE.

    Returns the :data:`RESULT_FIELDS` (floats; flags as bool), and with ``log_steps`` > 0 also
    ``tau`` and ``q``: (log_steps, n_joints) joint torques (before damping) and angles per step.
    """
    lib = load_driver()
    theta = np.asarray(theta, np.float64)
    weights = np.ascontiguousarray(theta[: layout.n_weights])
    period = float(theta[layout.n_weights])
    mm = np.ascontiguousarray(spec.muscle_matrix(), np.float64)
    res = np.zeros(len(RESULT_FIELDS))
    nj = spec.n_joints
    tau = np.zeros((max(log_steps, 0), nj))
    q = np.zeros_like(tau)
    null = ctypes.POINTER(ctypes.c_double)()
    rc = lib.worm_run(ctypes.byref(config), _ptr(mm), _ptr(weights), period, _ptr(res),
                      _ptr(tau) if log_steps > 0 else null, _ptr(q) if log_steps > 0 else null, int(max(log_steps, 0)))
    if rc != 0:
        raise ValueError("ODE driver rejected the model (sizes out of range)")
    out = {k: float(v) for k, v in zip(RESULT_FIELDS, res, strict=True)}
    for k in ("fell", "blew_up", "completed"):
        out[k] = bool(out[k])
    if log_steps > 0:
        out["tau"], out["q"] = tau, q
    return out


def muscle_torques(theta, layout, t) -> np.ndarray:
    """The C driver's tent-basis muscle torques at times ``t`` (s): (len(t), n_muscles)."""
    lib = load_driver()
    theta = np.asarray(theta, np.float64)
    w = np.ascontiguousarray(theta[: layout.n_weights])
    out = np.zeros((len(t), layout.n_muscles))
    row = np.zeros(layout.n_muscles)
    for i, ti in enumerate(np.asarray(t, float)):
        lib.worm_muscle_torques(_ptr(w), layout.n_muscles, layout.n_nodes, float(theta[layout.n_weights]),
                                layout.amplitude, float(ti), _ptr(row))
        out[i] = row
    return out


# -- the study -----------------------------------------------------------------------------


def nudge_copies(theta, layout, count: int, scale: float = 1e-6, seed: int = 0) -> np.ndarray:
    """``snakejax evaluate --nudges count``'s copies: (count, P), every one nudged, clipped."""
    if count < 0:
        raise ValueError(f"nudges must be >= 0, got {count}")
    lo, hi = layout.bounds()
    rng = np.random.default_rng(seed)
    theta = np.asarray(theta, float)
    return np.clip(theta + scale * (hi - lo) * rng.standard_normal((count, theta.size)), lo, hi)


def default_controllers() -> list[str]:
    """lee2009 and every controller file shipped in docs/controllers/ that the ODE driver can
    rebuild (:func:`check_spec`: the steered and travelling-wave gaits are left out)."""
    from snakejax import load_controller

    out = ["lee2009"]
    for p in sorted((common.ROOT / "docs" / "controllers").glob("*.json")):
        saved = load_controller(p)
        try:
            check_spec(saved.spec, saved.layout)
        except ValueError:
            continue
        out.append(str(p.relative_to(common.ROOT)))
    return out


def resolve(items) -> list[tuple[str, object]]:
    """Preset names / controller files → ``(label, SavedController)``; the label is the
    preset name or the file stem.  SystemExit with one line for an unknown name or bad file."""
    from snakejax import resolve_controller

    out = []
    for item in items:
        path = common.ROOT / item if not pathlib.Path(item).is_absolute() and (common.ROOT / item).exists() else item
        try:
            saved = resolve_controller(str(path))
        except (FileNotFoundError, ValueError) as e:
            raise SystemExit(f"--controllers {item!r}: {e}") from None
        try:
            check_spec(saved.spec, saved.layout)
        except ValueError as e:
            raise SystemExit(f"--controllers {item!r}: {e}") from None
        label = item if item == "lee2009" else pathlib.Path(item).stem
        if label in (lab for lab, _ in out):
            raise SystemExit(f"--controllers names {label!r} twice")
        out.append((label, saved))
    return out


def ode_rows(controllers, copies, dts, objective, contact=None, log=print) -> list[dict]:
    """Score every controller's copies in ODE at every dt, with and without stops
    (``contact``: see :func:`worm_config`)."""
    rows = []
    for label, saved in controllers:
        for dt in dts:
            for stops in (True, False):
                t0 = time.perf_counter()
                cfg = worm_config(saved.spec, saved.layout, objective, dt, stops, contact=contact)
                for i, theta in enumerate(copies[label]):
                    r = ode_rollout(theta, saved.spec, saved.layout, cfg)
                    rows.append(dict(controller=label, dt=float(dt), stops=stops, copy=i, score=r["score"],
                                     speed=r["speed"], distance=r["distance"], time=r["time"],
                                     max_roll_deg=math.degrees(r["max_roll"]), fell=r["fell"], blew_up=r["blew_up"],
                                     completed=r["completed"], anchor_drift=r["anchor_drift"]))
                sc = np.array([r["score"] for r in rows[-len(copies[label]):]])
                log(f"  {label:>22s}  dt {dt:<6g} stops {'on ' if stops else 'off'}: ODE {sc.mean():+.3f} ± "
                    f"{sc.std():.3f}  drift {max(r['anchor_drift'] for r in rows[-len(copies[label]):]):.3g}  "
                    f"({time.perf_counter() - t0:.1f} s)")
    return rows


def snakejax_scores(controllers, copies, objective, log=print) -> dict:
    """snakejax's scores of the same copies, default settings (dt 2 ms, float32):
    label → dict(score, fell, blew_up) arrays."""
    from snakejax import evaluate
    from snakejax.engine.evaluate import DEFAULT_DT

    out = {}
    for label, saved in controllers:
        t0 = time.perf_counter()
        o = evaluate(copies[label], spec=saved.spec, layout=saved.layout, config=objective)
        out[label] = dict(score=np.atleast_1d(np.asarray(o.score, float)), fell=np.atleast_1d(np.asarray(o.fell)),
                          blew_up=np.atleast_1d(np.asarray(o.blew_up)), dt=DEFAULT_DT)
        s = out[label]["score"][~out[label]["blew_up"]]
        log(f"  {label:>22s}  snakejax dt {DEFAULT_DT:g}: {s.mean():+.3f} ± {s.std():.3f}  ({time.perf_counter() - t0:.1f} s)")
    return out


def _stats(x) -> tuple[float, float, float, float]:
    x = np.asarray(x, float)
    if not x.size:
        return (math.nan,) * 4
    return float(x.mean()), float(x.std()), float(x.min()), float(x.max())


def summarize(rows, sj: dict | None) -> list[dict]:
    """One row per controller × dt × stops (see ``SUMMARY``); blown-up copies are counted and
    left out of the means, as ``snakejax evaluate --nudges`` does."""
    out = []
    for key in dict.fromkeys((r["controller"], r["dt"], r["stops"]) for r in rows):
        g = [r for r in rows if (r["controller"], r["dt"], r["stops"]) == key]
        ok = [r for r in g if not r["blew_up"]]
        mean, std, lo, hi = _stats([r["score"] for r in ok])
        drift = np.array([r["anchor_drift"] for r in g])
        row = dict(controller=key[0], dt=key[1], stops=key[2], copies=len(g), ode_mean=mean, ode_std=std,
                   ode_min=lo, ode_max=hi, ode_fell=sum(r["fell"] for r in ok), ode_blew_up=len(g) - len(ok),
                   ode_incomplete=sum(not r["completed"] for r in ok), anchor_drift_max=float(drift.max()),
                   anchor_drift_median=float(np.median(drift)))
        if sj is not None:
            s = sj[key[0]]
            good = ~s["blew_up"]
            m, sd, _, _ = _stats(s["score"][good])
            row.update(snakejax_dt=s["dt"], snakejax_mean=m, snakejax_std=sd, snakejax_fell=int(s["fell"][good].sum()),
                       snakejax_blew_up=int((~good).sum()))
        out.append(row)
    return out


def plot(summary, path=None):
    """ODE score mean ± std against dt per controller, stops on (solid) and off (dashed);
    snakejax's mean ± std over the same copies as a band at its dt.  Returns the figure."""
    import matplotlib.pyplot as plt

    labels = list(dict.fromkeys(r["controller"] for r in summary))
    dts = sorted({r["dt"] for r in summary})
    ncol = min(len(labels), 2)
    nrow = -(-len(labels) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.3 * nrow + 0.5), sharey=True, squeeze=False)
    for ax in axes.flat[len(labels):]:
        ax.set_visible(False)
    for ax, label in zip(axes.flat, labels, strict=False):
        for stops, style, off in ((True, "o-", 0.97), (False, "s--", 1.03)):
            g = sorted((r for r in summary if r["controller"] == label and r["stops"] == stops), key=lambda r: r["dt"])
            dt = np.array([r["dt"] for r in g])
            ax.errorbar(dt * off, [r["ode_mean"] for r in g], yerr=[r["ode_std"] for r in g], fmt=style, ms=4,
                        capsize=3, label=f"ODE, stops {'on' if stops else 'off'}")
        s = next(r for r in summary if r["controller"] == label)
        if not math.isnan(s.get("snakejax_mean", math.nan)):
            ax.axhspan(s["snakejax_mean"] - s["snakejax_std"], s["snakejax_mean"] + s["snakejax_std"], color="0.6",
                       alpha=0.3, lw=0, label=f"snakejax (dt {s['snakejax_dt']:g} s) mean ± std")
            ax.axhline(s["snakejax_mean"], color="0.4", lw=1)
        ax.set_xscale("log")
        ax.set_xticks(dts, [f"{d:g}" for d in dts])
        ax.minorticks_off()
        ax.axhline(0, color="k", lw=0.6)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("time step dt (s)")
        ax.grid(alpha=0.3)
    for row in axes:
        row[0].set_ylabel("score (length units / s)")
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.suptitle("ODE rebuild vs snakejax: mean ± std over nudged copies", fontsize=10)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=90)
    return fig


def table(summary) -> str:
    """Markdown table: controller × dt × stops → ODE and snakejax mean ± std, anchor drift."""
    lines = ["| controller | dt (s) | stops | ODE score (length/s) | ODE fell | snakejax score (dt 0.002) "
             "| max anchor drift (length) |", "|---|---|---|---|---|---|---|"]
    for r in summary:
        sj = (f"{r['snakejax_mean']:+.3f} ± {r['snakejax_std']:.3f}"
              if not math.isnan(r.get("snakejax_mean", math.nan)) else "—")
        lines.append(f"| {r['controller']} | {r['dt']:g} | {'±90°' if r['stops'] else 'none'} | "
                     f"{r['ode_mean']:+.3f} ± {r['ode_std']:.3f} | {r['ode_fell']}/{r['copies']} | {sj} | "
                     f"{r['anchor_drift_max']:.3g} |")
    return "\n".join(lines)


def _commit() -> str | None:
    try:
        r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=common.ROOT)
    except OSError:
        return None
    return r.stdout.strip() or None


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/ode", help="output folder (default results/ode)")
    p.add_argument("--quick", action="store_true", help="2 copies, dt 0.05 and 0.01, one short cycle (smoke test)")
    p.add_argument("--nudges", type=int, default=None, help="nudged copies per controller (default 15; quick 2)")
    p.add_argument("--nudge-scale", type=float, default=1e-6, help="nudge std, fraction of each range (default 1e-6)")
    p.add_argument("--nudge-seed", type=int, default=0, help="seed of the nudges (default 0, as snakejax evaluate)")
    p.add_argument("--dts", default=None, help=f"ODE steps in s, comma-separated (default {DEFAULT_DTS}; quick {QUICK_DTS})")
    p.add_argument("--controllers", default=None,
                   help="comma-separated presets / controller files (default lee2009 + docs/controllers/*.json)")
    p.add_argument("--contact-erp", type=float, default=None,
                   help="soft-contact ERP for every dt (with --contact-cfm; default: snakejax's spring at each dt)")
    p.add_argument("--contact-cfm", type=float, default=None, help="soft-contact CFM for every dt (with --contact-erp)")
    p.add_argument("--no-snakejax", action="store_true", help="skip the snakejax side (ODE only)")
    args = p.parse_args(argv)
    if (args.contact_erp is None) != (args.contact_cfm is None):
        raise SystemExit("--contact-erp and --contact-cfm go together")
    args.contact = None
    if args.contact_erp is not None:
        if not (0 < args.contact_erp <= 1 and args.contact_cfm >= 0 and math.isfinite(args.contact_cfm)):
            raise SystemExit(f"--contact-erp must be in (0, 1] and --contact-cfm >= 0, got {args.contact_erp:g}, "
                             f"{args.contact_cfm:g}")
        args.contact = (args.contact_erp, args.contact_cfm)
    if args.nudges is None:
        args.nudges = 2 if args.quick else 15
    if args.nudges < 0:
        raise SystemExit(f"--nudges must be >= 0 (0: the controllers themselves only), got {args.nudges}")
    if not (math.isfinite(args.nudge_scale) and args.nudge_scale > 0):
        raise SystemExit(f"--nudge-scale must be positive and finite, got {args.nudge_scale}")
    args.dts = common.parse_floats(args.dts or (QUICK_DTS if args.quick else DEFAULT_DTS), "--dts")
    bad = [d for d in args.dts if not (math.isfinite(d) and d > 0)]
    if bad:
        raise SystemExit(f"--dts must be positive, got {bad[0]:g}")
    args.controllers = ([c.strip() for c in args.controllers.split(",") if c.strip()] if args.controllers
                        else default_controllers())
    if not args.controllers:
        raise SystemExit("--controllers is empty")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    reason = ode_unavailable()
    if reason:
        print(f"ode_reference: ODE unavailable: {reason}", file=sys.stderr)
        return 2
    common.setup_jax()
    t_start = time.perf_counter()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    objective = common.objective_config(quick=args.quick)
    controllers = resolve(args.controllers)
    copies = {label: nudge_copies(s.params, s.layout, args.nudges, args.nudge_scale, args.nudge_seed)
              if args.nudges else np.asarray(s.params, float)[None] for label, s in controllers}
    print(f"{len(controllers)} controllers x {len(args.dts)} dts x stops on/off x {args.nudges} copies, "
          f"{objective.n_cycles} cycles of {objective.gait.march_time:g} s + <= {objective.gait.max_pause:g} s")
    rows = ode_rows(controllers, copies, args.dts, objective, contact=args.contact)
    t_ode = time.perf_counter() - t_start
    sj = None if args.no_snakejax else snakejax_scores(controllers, copies, objective)
    for r in rows:
        s = sj[r["controller"]] if sj else None
        r["snakejax_score"] = float(s["score"][r["copy"]]) if s else math.nan
        r["snakejax_fell"] = bool(s["fell"][r["copy"]]) if s else ""
    summary = summarize(rows, sj)
    common.write_csv(rows, out / "ode_reference.csv", ROWS)
    common.write_csv(summary, out / "ode_summary.csv", SUMMARY)
    import matplotlib.pyplot as plt

    plt.close(plot(summary, out / "ode_reference.png"))
    print()
    print(table(summary))
    info = dict(
        mode="quick" if args.quick else "full", dts=args.dts, nudges=args.nudges, nudge_scale=args.nudge_scale,
        nudge_seed=args.nudge_seed, snakejax=not args.no_snakejax,
        objective=dict(n_cycles=objective.n_cycles, march_time=objective.gait.march_time,
                       max_pause=objective.gait.max_pause),
        ode=dict(version=_ode_version(), stepper="dWorldStep", world_erp=0.2, world_cfm=1e-10, friction="dContactApprox1",
                 mu=1.0, contact_spring=CONTACT_STIFFNESS, contact_damper=CONTACT_DAMPING,
                 contact_erp_cfm={f"{dt:g}": args.contact or contact_erp_cfm(dt) for dt in args.dts}),
        controllers={label: (str(s.name), s.params.tolist()) for label, s in controllers},
        summary=[{k: _finite_or_none(v) for k, v in r.items()} for r in summary], commit=_commit(), python=platform.python_version(), machine=platform.machine(),
        ode_time=t_ode, wall_time=time.perf_counter() - t_start,
    )
    (out / "summary.json").write_text(json.dumps(info, indent=2, default=_json_default) + "\n")
    print(f"wrote ode_reference.csv, ode_summary.csv, ode_reference.png, summary.json to {out} "
          f"in {info['wall_time']:.1f} s (ODE {t_ode:.1f} s)")
    return 0


def _finite_or_none(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _json_default(x):
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(type(x).__name__)


def _ode_version() -> str | None:
    r = subprocess.run(["pkg-config", "--modversion", "ode"], capture_output=True, text=True) if shutil.which(
        "pkg-config") else None
    return r.stdout.strip() if r and r.returncode == 0 else None


if __name__ == "__main__":
    raise SystemExit(main())
