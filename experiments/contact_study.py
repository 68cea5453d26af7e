"""Choose the penalty-contact defaults (stiffness, damping, dt) by measurement.

Three measurements on the default 10-segment worm, semi-implicit Euler (the default
integrator), float32 (the default dtype; ``--x64`` for float64):

(a) rest: the straight worm released ``0.05`` above flat ground, no torque.  After
    ``t_rest`` (3 s): the deepest penetration ever and at the end (% of the cube side), the
    horizontal drift of the centre of mass, and whether the run blew up.
(b) dt convergence: the worm lying on flat ground driven by the travelling-wave torques
    ``tau_j(t) = 25 sin(2π t / 0.7 − 0.8 j)`` for ``t_wave`` (4 s): forward displacement of
    the centre of mass at each dt, against a fine reference (dt = 0.25 ms, same contact),
    at several horizons (1, 2, 4 s): ``rel_error`` = |x_dt(h) − x_ref(h)| / |x_ref(h)|, and
    ``traj_error`` = max over t ≤ h (0.1-s grid) of |x_dt(t) − x_ref(t)| / max |x_ref|.  This
    gait is chaotic (impacts, stick-slip): a twin of the reference started 1e-6 higher gives
    the *chaos floor*, the spread no dt can beat.  Over 4 s that floor is 5-350%, so the dt
    criterion is the COM path over the first 1 s (≈1.4 wave periods; floor ≲ 1.5%).
(c) incline creep on slope 0.5 (μ = 1 > tan θ, so the worm should stay put): the creep speed
    of the centre of mass down the slope after settling, for the elasto-plastic ``anchor``
    friction model and for the regularised ``velocity`` model as a function of
    ``velocity_eps`` (expected ≈ ε·s/√(1 − s²) with s = tan θ / μ).

Damping is given as a fraction ζ of critical damping for one cube (mass m) standing on its 4
bottom-corner springs: total stiffness 4k, critical damping 2√(4k m), i.e. ``c_crit = √(k m)``
per contact point, and ``damping = ζ √(k m)``.  The friction spring uses the same constants
(``tangential_stiffness = k``, ``tangential_damping = c``: ContactParams' defaults).

Runs sharing a friction model and a dt are stacked into one batch and advanced in fixed
chunks of :func:`snakejax.simulate` (``n_steps`` is static, dt is traced), so the whole study
compiles a handful of functions.  A group is one native batch of the engine (state of batch
shape (B,), torque program and dt per member); the members' contact constants and slopes
are (B,) leaves of the :class:`~snakejax.System`, which broadcast against the engine's
batch-last arrays, while the rest of the model stays a constant that the engine folds.
Usage::

    python experiments/contact_study.py [--out results/contact_study] [--quick] [--x64]

(set ``SNAKEJAX_JAX_CACHE=DIR`` to keep compiled functions between runs).

Writes ``contact_study.csv`` (tidy: one row per run, wave runs one row per horizon),
``rest_penetration.png``, ``dt_convergence.png``, ``incline_creep.png`` and
``recommendation.json`` into ``--out``, and prints a summary table and the recommended
(stiffness, damping, dt): the largest dt at which some (k, ζ) passes every check there and
at every smaller dt (rest penetration < 1%, settles, no blow-up, wave COM path within 5% of
the reference over 1 s, no creep on the slope) *and* still neither blows up nor buzzes at
twice that dt; among those the stiffest k (see :func:`recommend`).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import pathlib
import sys
import time

import matplotlib

matplotlib.use("Agg")

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

import snakejax as sj  # noqa: E402
from snakejax.model.state import frames, stack_states  # noqa: E402
from snakejax.physics.kinematics import forward_kinematics, point_positions  # noqa: E402
from snakejax.physics.params import Params  # noqa: E402

CSV_NAME = "contact_study.csv"
FIGURES = ("rest_penetration.png", "dt_convergence.png", "incline_creep.png")
COLUMNS = (
    "study",  # rest | wave | wave_ref | wave_ref_perturbed | incline
    "friction_model",
    "stiffness",
    "damping_ratio",
    "damping",
    "dt",
    "duration",
    "slope",
    "friction",
    "velocity_eps",
    "blew_up",
    "blowup_time",
    "max_penetration_pct",
    "final_penetration_pct",
    "horizontal_drift",
    "final_kinetic_energy",
    "horizon",
    "distance",
    "ref_distance",
    "rel_error",
    "chaos_floor",
    "traj_error",
    "creep_speed",
    "creep_predicted",
)

WAVE_AMPLITUDE = 25.0
WAVE_PERIOD = 0.7
WAVE_LAG = 0.8
REST_CLEARANCE = 0.05
PERTURBATION = 1e-6  # extra initial clearance of the chaos-floor twin of each reference
SLOPE = 0.5
MU = 1.0
CREEP_K, CREEP_ZETA = 1e4, 0.5  # contact constants of the velocity-model creep sweep


@dataclasses.dataclass(frozen=True)
class Config:
    stiffnesses: tuple[float, ...]
    damping_ratios: tuple[float, ...]
    dts: tuple[float, ...]
    dt_ref: float
    t_rest: float
    t_wave: float
    t_incline: float
    t_settle: float
    eps_list: tuple[float, ...]
    chunk: int
    horizons: tuple[float, ...]  # wave displacement compared at these times
    conv_horizon: float  # ... and judged at this one
    max_pen_pct: float = 1.0  # rest drop, % of the cube side
    max_rel_error: float = 0.05  # wave COM path vs the fine reference ("within a few %")
    max_rest_ke: float = 1e-3  # "settled" after the rest drop (mass·side²/s²)
    max_creep: float = 1e-3  # anchor friction on the slope (side/s)


FULL = Config(
    stiffnesses=(2e3, 5e3, 1e4, 2e4, 5e4),
    damping_ratios=(0.25, 0.5, 1.0),
    dts=(0.5e-3, 1e-3, 2e-3, 4e-3),
    dt_ref=0.25e-3,
    t_rest=3.0,
    t_wave=4.0,
    t_incline=3.0,
    t_settle=1.0,
    eps_list=(1e-3, 3e-3, 1e-2, 3e-2, 1e-1),
    chunk=250,
    horizons=(1.0, 2.0, 4.0),
    conv_horizon=1.0,
)
QUICK = Config(
    stiffnesses=(2e3, 1e4, 5e4),
    damping_ratios=(0.5,),
    dts=(1e-3, 2e-3, 4e-3),
    dt_ref=0.5e-3,
    t_rest=1.0,
    t_wave=1.0,
    t_incline=1.0,
    t_settle=0.5,
    eps_list=(1e-3, 1e-2, 1e-1),
    chunk=125,
    horizons=(0.5, 1.0),
    conv_horizon=1.0,
)


# --------------------------------------------------------------------------- model pieces


class Wave(sj.Policy):
    """``tau_j(t) = amp · sin(ω t − lag_j)``; ``amp = 0`` gives the torque-free runs.

    One worm: ``amp``, ``omega`` scalars, ``lag`` (nj,); a batch: ``amp``, ``omega`` (B,),
    ``lag`` (nj, B)."""

    amp: jax.Array
    omega: jax.Array
    lag: jax.Array

    def __call__(self, t, state, kin, carry):
        return self.amp * jnp.sin(self.omega * t - self.lag), carry


@dataclasses.dataclass(frozen=True)
class Run:
    study: str
    friction_model: str
    stiffness: float
    damping_ratio: float
    dt: float
    duration: float
    slope: float = 0.0
    velocity_eps: float = 0.01
    amplitude: float = 0.0
    clearance: float = 0.0

    @property
    def damping(self) -> float:
        return self.damping_ratio * math.sqrt(self.stiffness * sj.WormSpec().mass)


def build(run: Run, dtype):
    k, c = run.stiffness, run.damping
    contact = sj.ContactParams(
        stiffness=k,
        damping=c,
        friction=MU,
        tangential_stiffness=k,
        tangential_damping=c,
        friction_model=run.friction_model,
        velocity_eps=run.velocity_eps,
    )
    system = sj.make_system(contact=contact, terrain=sj.Plane(run.slope), dtype=dtype)
    state = sj.initial_state(system, clearance=run.clearance)
    nj = system.spec.n_joints
    policy = Wave(
        amp=jnp.asarray(run.amplitude, dtype),
        omega=jnp.asarray(2 * np.pi / WAVE_PERIOD, dtype),
        lag=jnp.asarray(WAVE_LAG * np.arange(nj), dtype),
    )
    return system, state, policy, jnp.asarray(run.dt, dtype)


def deepest(system, state):
    """Deepest penetration over all contact points (0 if none touch), per candidate ``(*batch)``:
    ``d = (h(x, y) − p_z) n_z``, the depth the contact law uses."""
    prm = Params(system, len(state.batch_shape))
    px, py, pz = point_positions(prm, forward_kinematics(system, state))  # (nb, P, *batch) each
    h, n = prm.ground(px, py)
    return jnp.maximum(jnp.max((h - pz) * n[2], axis=(0, 1)), 0.0)


_CHUNK_FNS: dict = {}


SAMPLE_STRIDE = 25  # steps between COM samples: 25·dt divides 0.1 s for every dt of the grids


def with_physics(base, contact, slope):
    """``base`` with the members' contact constants and slopes, leaves of shape (B,), put in."""
    return eqx.tree_at(lambda s: (s.contact, s.terrain.slope), base, (contact, slope))


def chunk_fn(n_steps: int, friction_model: str, dtype):
    """Advance every member ``n_steps`` steps of its own dt, as one native batch (B,).

    Only the leaves that differ between members — contact constants and slope, (B,) arrays
    that broadcast against the engine's batch-last arrays — are arguments; the rest of the
    model is a constant of the compiled program, which the engine folds at trace time.
    (Not ``jax.vmap`` over members: under vmap the engine's materialisation barriers turn
    into selects and XLA:CPU compiles the step for tens of minutes.)"""
    key = (n_steps, friction_model, jnp.dtype(dtype).name)
    if key not in _CHUNK_FNS:
        base = sj.make_system(contact=sj.ContactParams(friction_model=friction_model), dtype=dtype)

        def run(contact, slope, state, policy, dt):
            system = with_physics(base, contact, slope)
            traj = sj.simulate(system, state, policy, dt, n_steps, stride=SAMPLE_STRIDE)
            f = traj.final
            # COM and kinetic energy depend on masses and geometry only: the base model's.
            com, ke = sj.center_of_mass(base, f), sj.kinetic_energy(base, f)
            x = sj.center_of_mass(base, frames(traj.states))[0]  # records as a (B, T) batch -> (B, T)
            return f, traj.blew_up, traj.blowup_time, traj.max_depth, com.T, deepest(system, f), ke, x

        _CHUNK_FNS[key] = jax.jit(run)
    return _CHUNK_FNS[key]


def run_group(runs: list[Run], dt: float, cfg: Config, dtype, pad_to: int = 0) -> list[dict]:
    """Simulate runs sharing a friction model and dt as one batch; per-chunk-end records.

    The batch is padded (with copies of the last run, dropped afterwards) to ``pad_to`` members
    so that groups of one friction model share a single compiled function."""
    t_end = max(r.duration for r in runs)
    n_real = len(runs)
    runs = list(runs) + [runs[-1]] * max(0, pad_to - len(runs))
    chunk_T = cfg.chunk * dt
    n_chunks = int(round(t_end / chunk_T))
    assert abs(n_chunks * chunk_T - t_end) < 1e-9, (t_end, dt)
    members = [build(r, dtype) for r in runs]
    last = lambda *x: jnp.stack(x, axis=-1)  # noqa: E731  (batch last)
    contact = jax.tree_util.tree_map(last, *[m[0].contact for m in members])
    slope = last(*[m[0].terrain.slope for m in members])
    state = stack_states([m[1] for m in members])
    policy, dts = jax.tree_util.tree_map(last, *[m[2:] for m in members])
    fn = chunk_fn(cfg.chunk, runs[0].friction_model, dtype)
    B = len(runs)
    system = members[0][0]  # masses and geometry (COM, kinetic energy) are shared
    com0 = np.asarray(sj.center_of_mass(system, state), dtype=float).T
    blew = np.zeros(B, bool)
    t_blow = np.full(B, np.inf)
    times, coms, depth_now, depth_max, blew_at = [0.0], [com0], [np.zeros(B)], [np.zeros(B)], [blew.copy()]
    kes = [np.asarray(sj.kinetic_energy(system, state), dtype=float)]
    run_max = np.zeros(B)
    xs = [com0[:, :1]]  # COM x every SAMPLE_STRIDE steps
    for i in range(n_chunks):
        state, b, tb, md, com, dn, ke, x = fn(contact, slope, state, policy, dts)
        xs.append(np.asarray(x, float))
        b, tb, md = np.asarray(b), np.asarray(tb, float), np.asarray(md, float)
        t_blow = np.where(~blew & b, tb, t_blow)
        run_max = np.where(blew, run_max, np.maximum(run_max, md))
        blew = blew | b
        times.append((i + 1) * chunk_T)
        coms.append(np.asarray(com, float))
        depth_now.append(np.asarray(dn, float))
        kes.append(np.asarray(ke, float))
        depth_max.append(run_max.copy())
        blew_at.append(blew.copy())
    times = np.asarray(times)
    out = []
    for m, r in enumerate(runs[:n_real]):
        out.append(
            dict(
                run=r,
                times=times,
                com=np.stack([c[m] for c in coms]),
                depth_now=np.array([d[m] for d in depth_now]),
                ke=np.array([e[m] for e in kes]),
                depth_max=np.array([d[m] for d in depth_max]),
                blew=np.array([b[m] for b in blew_at]),
                sample_dt=SAMPLE_STRIDE * dt,
                x=np.concatenate([x[m] for x in xs]),
                blowup_time=float(t_blow[m]),
            )
        )
    return out


def at_time(rec, t):
    i = int(np.argmin(np.abs(rec["times"] - t)))
    assert abs(rec["times"][i] - t) < 1e-9, (rec["times"][i], t)
    return i


def creep_prediction(eps, slope=SLOPE, mu=MU):
    s = slope / mu  # tan θ / μ: the friction fraction needed to hold the worm
    return eps * s / math.sqrt(1.0 - s * s)


# --------------------------------------------------------------------------- the study


def plan(cfg: Config) -> dict[tuple[str, float], list[Run]]:
    groups: dict[tuple[str, float], list[Run]] = {}
    for dt in cfg.dts:
        g = groups.setdefault(("anchor", dt), [])
        for k in cfg.stiffnesses:
            for z in cfg.damping_ratios:
                g.append(Run("rest", "anchor", k, z, dt, cfg.t_rest, clearance=REST_CLEARANCE))
                g.append(Run("wave", "anchor", k, z, dt, cfg.t_wave, amplitude=WAVE_AMPLITUDE))
                g.append(Run("incline", "anchor", k, z, dt, cfg.t_incline, slope=SLOPE))
        gv = groups.setdefault(("velocity", dt), [])
        for eps in cfg.eps_list:
            gv.append(Run("incline", "velocity", CREEP_K, CREEP_ZETA, dt, cfg.t_incline, slope=SLOPE, velocity_eps=eps))
    g = groups.setdefault(("anchor", cfg.dt_ref), [])
    for k in cfg.stiffnesses:
        for z in cfg.damping_ratios:
            g.append(Run("wave_ref", "anchor", k, z, cfg.dt_ref, cfg.t_wave, amplitude=WAVE_AMPLITUDE))
            g.append(
                Run(
                    "wave_ref_perturbed",
                    "anchor",
                    k,
                    z,
                    cfg.dt_ref,
                    cfg.t_wave,
                    amplitude=WAVE_AMPLITUDE,
                    clearance=PERTURBATION,
                )
            )
    return groups


WAVE_STUDIES = ("wave", "wave_ref", "wave_ref_perturbed")
TRAJ_DT = 0.1  # COM paths are compared on this time grid


def rows_from(records: list[dict], cfg: Config, side: float) -> list[dict]:
    """One row per run; wave runs get one row per comparison horizon."""

    def disp(rec, t):
        i = at_time(rec, t)
        return np.nan if rec["blew"][i] else float(rec["com"][i, 0] - rec["com"][0, 0])

    def rel(d, ref):
        return abs(d - ref) / abs(ref) if np.isfinite(d) and np.isfinite(ref) and ref != 0 else np.nan

    def path(rec, h):
        """COM x − x(0) on the common grid 0.1, 0.2, ... h s (NaN if it blew up by h)."""
        if rec["blew"][at_time(rec, h)]:
            return np.full(int(round(h / TRAJ_DT)), np.nan)
        t = TRAJ_DT * np.arange(1, int(round(h / TRAJ_DT)) + 1)
        j = np.round(t / rec["sample_dt"]).astype(int)
        assert np.allclose(j * rec["sample_dt"], t), "sample grid must contain the 0.1-s grid"
        return rec["x"][j] - rec["x"][0]

    def traj_err(p, p_ref):
        scale = np.max(np.abs(p_ref))
        return float(np.max(np.abs(p - p_ref)) / scale) if np.all(np.isfinite(p)) and scale > 0 else np.nan

    ref, twin, ref_path = {}, {}, {}
    for rec in records:
        r = rec["run"]
        if r.study in ("wave_ref", "wave_ref_perturbed"):
            for h in cfg.horizons:
                (ref if r.study == "wave_ref" else twin)[(r.stiffness, r.damping_ratio, h)] = disp(rec, h)
                if r.study == "wave_ref":
                    ref_path[(r.stiffness, r.damping_ratio, h)] = path(rec, h)
    rows = []
    for rec in records:
        r = rec["run"]
        horizons = cfg.horizons if r.study in WAVE_STUDIES else (r.duration,)
        for h in horizons:
            i = at_time(rec, h)
            blew = bool(rec["blew"][i])
            row = {c: np.nan for c in COLUMNS}
            row.update(
                study=r.study,
                friction_model=r.friction_model,
                stiffness=r.stiffness,
                damping_ratio=r.damping_ratio,
                damping=r.damping,
                dt=r.dt,
                duration=r.duration,
                horizon=h,
                slope=r.slope,
                friction=MU,
                velocity_eps=r.velocity_eps if r.friction_model == "velocity" else np.nan,
                blew_up=blew,
                blowup_time=rec["blowup_time"] if blew else np.nan,
            )
            if r.study == "incline":
                row["creep_predicted"] = (
                    creep_prediction(r.velocity_eps, r.slope) if r.friction_model == "velocity" else 0.0
                )
            if not blew:
                row["max_penetration_pct"] = 100 * rec["depth_max"][i] / side
                row["final_penetration_pct"] = 100 * rec["depth_now"][i] / side
                d = rec["com"][i] - rec["com"][0]
                row["horizontal_drift"] = float(np.hypot(d[0], d[1]))
                row["final_kinetic_energy"] = float(rec["ke"][i])
                if r.study in WAVE_STUDIES:
                    key = (r.stiffness, r.damping_ratio, h)
                    rd = ref.get(key, np.nan)
                    row.update(
                        distance=float(d[0]),
                        ref_distance=rd,
                        rel_error=rel(float(d[0]), rd),
                        chaos_floor=rel(twin.get(key, np.nan), rd),
                    )
                    if key in ref_path:
                        row["traj_error"] = traj_err(path(rec, h), ref_path[key])
                if r.study == "incline":
                    j = at_time(rec, cfg.t_settle)
                    down = -np.array([1.0, 0.0, r.slope]) / math.hypot(1.0, r.slope)  # downhill unit tangent
                    if not rec["blew"][j]:
                        row["creep_speed"] = float((rec["com"][i] - rec["com"][j]) @ down / (h - cfg.t_settle))
            rows.append(row)
    return rows


def write_csv(rows, path):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for row in rows:
            out = {}
            for k in COLUMNS:
                v = row[k]
                if isinstance(v, (bool, np.bool_)):
                    out[k] = int(v)
                elif isinstance(v, float) and math.isnan(v):
                    out[k] = ""
                elif isinstance(v, float):
                    out[k] = f"{v:.6g}"
                else:
                    out[k] = v
            w.writerow(out)


def index_rows(rows, cfg: Config) -> dict:
    """(k, ζ, dt) → {"rest", "wave" (at the convergence horizon), "wave_end" (at the last
    horizon), "incline" (anchor friction)} rows."""
    by = {}
    for r in rows:
        if r["study"] == "wave" and r["horizon"] == cfg.horizons[-1]:
            by.setdefault((r["stiffness"], r["damping_ratio"], r["dt"]), {})["wave_end"] = r
        if (
            r["study"] == "rest"
            or (r["study"] == "wave" and r["horizon"] == cfg.conv_horizon)
            or (r["study"] == "incline" and r["friction_model"] == "anchor")
        ):
            by.setdefault((r["stiffness"], r["damping_ratio"], r["dt"]), {})[r["study"]] = r
    return by


def failed_checks(by, cfg: Config, k, z, dt) -> list[str]:
    """The checks (k, ζ, dt) fails; empty if it passes them all.

    * rest drop: no blow-up, deepest penetration ever < ``max_pen_pct`` of the side, settled
      (final kinetic energy < ``max_rest_ke``);
    * travelling wave: no blow-up (over the whole run), distance at ``conv_horizon`` within
      ``max_rel_error`` of the fine reference;
    * incline (anchor friction): no blow-up, |creep| < ``max_creep``.

    The wave's peak penetration is reported, not required: its 25-unit torques slam segments
    into the ground and no stiffness of the grid keeps that under 1%.
    """
    e = by.get((k, z, dt), {})
    if not {"rest", "wave", "incline"} <= set(e):
        return ["missing"]
    rest, wave, inc = e["rest"], e["wave"], e["incline"]
    wave_end = e.get("wave_end", wave)
    bad = [f"{n} blew up" for n, r in (("rest", rest), ("wave", wave_end), ("incline", inc)) if r["blew_up"]]
    if bad:
        return bad
    if not rest["max_penetration_pct"] < cfg.max_pen_pct:
        bad.append(f"rest pen {rest['max_penetration_pct']:.2f}%")
    if not rest["final_kinetic_energy"] < cfg.max_rest_ke:
        bad.append(f"unsettled KE {rest['final_kinetic_energy']:.1g}")
    if not wave["traj_error"] < cfg.max_rel_error:
        bad.append(f"wave err {100 * wave['traj_error']:.0f}%")
    if not abs(inc["creep_speed"]) < cfg.max_creep:
        bad.append(f"creep {inc['creep_speed']:.1g}")
    return bad


def recommend(rows, cfg: Config) -> dict:
    """The recommended (k, ζ, dt):

    1. it passes :func:`failed_checks` at that dt *and at every smaller dt of the grid*;
    2. stability margin: at the next larger dt of the grid (which must exist) the same (k, ζ)
       still neither blows up nor buzzes (rest drop settled, no blow-up anywhere);
    3. among those, the largest dt (cheapest), then the stiffest spring (least sinkage: the
       static penetration is ∝ 1/k), then the smaller wave path error.
    """
    by = index_rows(rows, cfg)

    def stable(k, z, dt):
        e = by.get((k, z, dt), {})
        if not {"rest", "wave", "incline"} <= set(e) or any(r["blew_up"] for r in e.values()):
            return False
        return bool(e["rest"]["final_kinetic_energy"] < cfg.max_rest_ke)

    dts = sorted(cfg.dts)
    best = None
    for di, dt in enumerate(dts[:-1]):
        for k in cfg.stiffnesses:
            for z in cfg.damping_ratios:
                if any(failed_checks(by, cfg, k, z, d) for d in dts[: di + 1]):
                    continue
                if not stable(k, z, dts[di + 1]):
                    continue
                e = by[(k, z, dt)]
                cand = dict(
                    stiffness=k,
                    damping_ratio=z,
                    damping=z * math.sqrt(k * sj.WormSpec().mass),
                    dt=dt,
                    margin_dt=dts[di + 1],
                    rest_max_penetration_pct=e["rest"]["max_penetration_pct"],
                    rest_final_penetration_pct=e["rest"]["final_penetration_pct"],
                    rest_drift=e["rest"]["horizontal_drift"],
                    wave_max_penetration_pct=e["wave_end"]["max_penetration_pct"],
                    wave_rel_error=e["wave"]["rel_error"],
                    wave_traj_error=e["wave"]["traj_error"],
                    wave_horizon=cfg.conv_horizon,
                    wave_rel_error_end=e["wave_end"]["rel_error"],
                    wave_chaos_floor_end=e["wave_end"]["chaos_floor"],
                    wave_horizon_end=cfg.horizons[-1],
                    incline_creep=e["incline"]["creep_speed"],
                )
                key = (dt, k, -cand["wave_traj_error"])
                if best is None or key > best[0]:
                    best = (key, cand)
    return best[1] if best else {}


# --------------------------------------------------------------------------- figures


def _fmt_k(k):
    return f"{k:.0e}".replace("e+0", "e")


def plot_rest(rows, cfg, path):
    rest = [r for r in rows if r["study"] == "rest"]
    zs = cfg.damping_ratios
    fig, axes = plt.subplots(1, len(zs), figsize=(4.2 * len(zs), 3.6), squeeze=False, sharey=True)
    for ax, z in zip(axes[0], zs, strict=True):
        for dt in cfg.dts:
            sel = sorted((r for r in rest if r["damping_ratio"] == z and r["dt"] == dt), key=lambda r: r["stiffness"])
            ks = np.array([r["stiffness"] for r in sel])
            pen = np.array([r["max_penetration_pct"] for r in sel], float)
            blew = np.array([r["blew_up"] for r in sel])
            ke = np.array([r["final_kinetic_energy"] for r in sel], float)
            (ln,) = ax.plot(ks[~blew], pen[~blew], "o-", label=f"dt = {dt * 1e3:g} ms")
            buzz = ~blew & ~(ke < cfg.max_rest_ke)
            if buzz.any():  # not blown up, but never comes to rest: numerically unstable
                ax.plot(ks[buzz], pen[buzz], "o", ms=11, mfc="none", mec="k", mew=1.2)
            if blew.any():
                ax.plot(ks[blew], np.full(blew.sum(), 20.0), "x", color=ln.get_color(), ms=9, mew=2)
        ax.plot([], [], "o", ms=11, mfc="none", mec="k", label="never settles (KE > %g)" % cfg.max_rest_ke)
        ax.axhline(cfg.max_pen_pct, color="k", ls="--", lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(cfg.stiffnesses, [_fmt_k(k) for k in cfg.stiffnesses])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("contact stiffness k (damping ζ·√(k m) per point)")
        ax.set_title(f"rest drop, ζ = {z:g}")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel(f"max penetration (% of side)\nafter a {REST_CLEARANCE:g} drop (× at top: blew up)")
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_convergence(rows, cfg, path):
    zs = cfg.damping_ratios
    hs = sorted({cfg.conv_horizon, cfg.horizons[-1]})
    fig, axes = plt.subplots(
        len(hs), len(zs), figsize=(max(4.2 * len(zs), 6.0), 3.4 * len(hs)), squeeze=False, sharey=True, sharex=True
    )
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for axrow, h in zip(axes, hs, strict=True):
        # the judged horizon: the whole COM path up to h; the last horizon: the endpoint (the brief's 4-s distance)
        metric = "traj_error" if h == cfg.conv_horizon else "rel_error"
        for ax, z in zip(axrow, zs, strict=True):
            for ci, k in enumerate(cfg.stiffnesses):
                col = colors[ci % len(colors)]
                sel = sorted(
                    (
                        r
                        for r in rows
                        if r["study"] == "wave"
                        and r["horizon"] == h
                        and r["damping_ratio"] == z
                        and r["stiffness"] == k
                    ),
                    key=lambda r: r["dt"],
                )
                dts = np.array([r["dt"] for r in sel]) * 1e3
                err = np.array([r[metric] for r in sel], float)
                good = np.isfinite(err)
                ax.plot(dts[good], np.maximum(err[good], 1e-5), "o-", color=col, label=f"k = {_fmt_k(k)}")
                if (~good).any():
                    ax.plot(dts[~good], np.full((~good).sum(), 3.0), "x", color=col, ms=9, mew=2)
                floor = [
                    r[metric]
                    for r in rows
                    if r["study"] == "wave_ref_perturbed"
                    and r["horizon"] == h
                    and r["damping_ratio"] == z
                    and r["stiffness"] == k
                ]
                if floor and np.isfinite(floor[0]):
                    ax.plot([cfg.dt_ref * 1e3], [max(floor[0], 1e-5)], "s", mfc="none", color=col, ms=8)
            ax.axhline(cfg.max_rel_error, color="k", ls="--", lw=1)
            ax.set_xscale("log", base=2)
            ticks = sorted({*cfg.dts, cfg.dt_ref})
            ax.set_xticks([t * 1e3 for t in ticks], [f"{t * 1e3:g}" for t in ticks])
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_yscale("log")
            what = f"COM path over [0, {h:g}] s" if metric == "traj_error" else f"distance at {h:g} s"
            ax.set_title(f"wave, ζ = {z:g}: {what}", fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
        axrow[0].set_ylabel(f"relative error vs dt = {cfg.dt_ref * 1e3:g} ms")
    for ax in axes[-1]:
        ax.set_xlabel("dt (ms)")
    axes[0][-1].legend(fontsize=8)
    fig.text(
        0.5,
        0.005,
        f"□ at the reference dt: chaos floor (reference vs its twin started {PERTURBATION:g} higher)\n"
        f"× blew up;  dashed: the {100 * cfg.max_rel_error:g}% criterion",
        ha="center",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0.07 if len(hs) == 1 else 0.045, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_creep(rows, cfg, path):
    inc = [r for r in rows if r["study"] == "incline"]
    fig, ax = plt.subplots(figsize=(5.6, 4.0))
    eps = np.array(cfg.eps_list)
    grid = np.geomspace(eps.min(), eps.max(), 50)
    ax.plot(grid, [creep_prediction(e) for e in grid], "k--", lw=1, label="ε·s/√(1−s²), s = tanθ/μ")
    floor = 1e-7
    for dt in cfg.dts:
        sel = sorted(
            (r for r in inc if r["friction_model"] == "velocity" and r["dt"] == dt), key=lambda r: r["velocity_eps"]
        )
        e = np.array([r["velocity_eps"] for r in sel])
        v = np.array([r["creep_speed"] for r in sel], float)
        good = np.isfinite(v)
        (ln,) = ax.plot(e[good], np.maximum(np.abs(v[good]), floor), "o-", label=f"velocity, dt = {dt * 1e3:g} ms")
        if (~good).any():
            ax.plot(e[~good], np.full((~good).sum(), 1.0), "x", color=ln.get_color(), ms=9, mew=2)
        anc = [
            r
            for r in inc
            if r["friction_model"] == "anchor"
            and r["dt"] == dt
            and r["stiffness"] == CREEP_K
            and r["damping_ratio"] == CREEP_ZETA
        ]
        if anc and np.isfinite(anc[0]["creep_speed"]):
            ax.axhline(max(abs(anc[0]["creep_speed"]), floor), color=ln.get_color(), ls=":", lw=1.2)
    ax.plot([], [], "k:", label="anchor model (per dt), |creep|")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("velocity_eps ε")
    ax.set_ylabel("creep speed down the slope (length/s)\n(floored at 1e-7; × at top: blew up)")
    ax.set_title(f"slope {SLOPE:g}, μ = {MU:g}, k = {CREEP_K:g}, ζ = {CREEP_ZETA:g}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- entry point


def summary_table(rows, cfg) -> str:
    by = index_rows(rows, cfg)
    h1, h2 = cfg.conv_horizon, cfg.horizons[-1]
    refs = {(r["stiffness"], r["damping_ratio"], r["horizon"]): r for r in rows if r["study"] == "wave_ref_perturbed"}
    f = lambda x, p: "-" if not np.isfinite(x) else f"{x:.{p}f}"  # noqa: E731
    g = lambda x: "-" if not np.isfinite(x) else f"{x:.1e}"  # noqa: E731
    hdr = (
        f"{'k':>5} {'zeta':>4} {'dt ms':>5} | {'rest max%':>9} {'final%':>6} {'drift':>7} {'KE':>7} | "
        f"{'wave max%':>9} {f'path{h1:g}s':>8} {f'end{h2:g}s':>8} | {'creep':>8} | verdict"
    )
    lines = [hdr, "-" * len(hdr)]
    for k in cfg.stiffnesses:
        for z in cfg.damping_ratios:
            for dt in cfg.dts:
                e = by[(k, z, dt)]
                a, w, w2, c = e["rest"], e["wave"], e["wave_end"], e["incline"]
                bad = failed_checks(by, cfg, k, z, dt)
                lines.append(
                    f"{_fmt_k(k):>5} {z:>4g} {dt * 1e3:>5g} | {f(a['max_penetration_pct'], 3):>9} "
                    f"{f(a['final_penetration_pct'], 3):>6} {g(a['horizontal_drift']):>7} "
                    f"{g(a['final_kinetic_energy']):>7} | {f(w2['max_penetration_pct'], 2):>9} "
                    f"{f(w['traj_error'], 4):>8} {f(w2['rel_error'], 4):>8} | {g(c['creep_speed']):>8} | "
                    f"{'ok' if not bad else ', '.join(bad)}"
                )
            r1, r2 = refs.get((k, z, h1)), refs.get((k, z, h2))
            if r1 is not None and r2 is not None:
                note = (
                    f"ref dt {cfg.dt_ref * 1e3:g} ms: x({h1:g}s) = {r1['ref_distance']:.3f}, "
                    f"x({h2:g}s) = {r2['ref_distance']:.3f}; chaos floor"
                )
                lines.append(
                    f"{_fmt_k(k):>5} {z:>4g} {'ref':>5} | {note:>52} "
                    f"{f(r1['traj_error'], 4):>8} {f(r2['rel_error'], 4):>8} |"
                )
    lines.append("")
    lines.append(
        f"incline creep, slope {SLOPE:g}, mu {MU:g}, k {CREEP_K:g}, zeta {CREEP_ZETA:g}"
        " (side/s down the slope; predicted in brackets):"
    )
    inc = [
        r for r in rows if r["study"] == "incline" and r["stiffness"] == CREEP_K and r["damping_ratio"] == CREEP_ZETA
    ]
    for dt in cfg.dts:
        parts = []
        for r in sorted((r for r in inc if r["dt"] == dt), key=lambda r: np.nan_to_num(r["velocity_eps"], nan=-1)):
            tag = "anchor" if r["friction_model"] == "anchor" else f"eps {r['velocity_eps']:g}"
            val = "blew up" if r["blew_up"] else f"{r['creep_speed']:.2g}"
            parts.append(f"{tag}: {val} [{r['creep_predicted']:.2g}]")
        lines.append(f"  dt {dt * 1e3:g} ms  " + "; ".join(parts))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/contact_study", help="output folder (default: results/contact_study)")
    p.add_argument("--quick", action="store_true", help="small grid and short runs (< ~90 s), same outputs")
    p.add_argument("--x64", action="store_true", help="simulate in float64 (default float32, the library default)")
    args = p.parse_args(argv)
    cache = os.environ.get("SNAKEJAX_JAX_CACHE")
    if cache:  # opt-in persistent compilation cache (the test suite's conftest uses the same variable)
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.float64 if args.x64 else jnp.float32
    cfg = QUICK if args.quick else FULL
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    side = sj.WormSpec().side

    t0 = time.perf_counter()
    records = []
    groups = plan(cfg)
    pad = {m: max(len(r) for (mm, _), r in groups.items() if mm == m) for m, _ in groups}
    for (model, dt), runs in groups.items():
        t1 = time.perf_counter()
        records += run_group(runs, dt, cfg, dtype, pad_to=pad[model])
        print(
            f"  {model:8s} dt={dt * 1e3:5.2f} ms: {len(runs):3d} runs in {time.perf_counter() - t1:5.1f} s", flush=True
        )
    rows = rows_from(records, cfg, side)
    write_csv(rows, out / CSV_NAME)
    plot_rest(rows, cfg, out / FIGURES[0])
    plot_convergence(rows, cfg, out / FIGURES[1])
    plot_creep(rows, cfg, out / FIGURES[2])
    rec = recommend(rows, cfg)
    (out / "recommendation.json").write_text(
        json.dumps(dict(mode="quick" if args.quick else "full", dtype=str(jnp.dtype(dtype)), **rec), indent=2)
    )

    print()
    print(summary_table(rows, cfg))
    print()
    if rec:
        print(
            f"recommended: stiffness = {rec['stiffness']:g}, damping = {rec['damping']:.4g} "
            f"(zeta = {rec['damping_ratio']:g} of critical), dt = {rec['dt'] * 1e3:g} ms "
            f"[rest max penetration {rec['rest_max_penetration_pct']:.3f}%, wave max "
            f"{rec['wave_max_penetration_pct']:.3f}%, wave path error over {cfg.conv_horizon:g} s "
            f"{100 * rec['wave_traj_error']:.2f}%]"
        )
    else:
        print("recommended: none of the grid meets every criterion")
    print(f"wrote {out / CSV_NAME}, {', '.join(FIGURES)} and recommendation.json in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
