"""Where does chaos defeat gradients?  The study's diagnostics.

* :func:`horizon_diagnostics` — gradient norm and the spread of per-sample gradients within
  σ_d of each stage controller against the horizon (¼ … ``diag_periods`` periods), dt and
  contact stiffness; the finite-time Lyapunov exponent from the tangent's growth
  (:func:`tangent_batch`: :func:`snakejax.task.chaos.tangent_records` for a chunk of
  controllers as one native batch, one compiled program for every dt and stiffness);
* :func:`cosine_diagnostics` — first- vs zeroth-order estimates of ∇F_σ (through the ledger);
* :func:`slice_diagnostics` — 1-D slices of the objective at scales 1e-9 … 1e-1 (float64);
* :func:`transfer_scores` — every run's best controller on the original's objective.
"""

from __future__ import annotations

import math
import time
import types


def tangent_batch(system, thetas, directions, dts, n_steps, record_every, layout, gait=None):
    """:func:`snakejax.task.chaos.tangent_records` for R controllers at once, natively batched.

    The R controllers × K tangent directions run as one batch of the engine, lanes (K, R):
    one ``jax.jvp`` of one simulation (the primal is the same for the K lanes of a row).
    ``tangent_records`` takes one controller and one dt; mapping it over rows with
    ``jax.vmap`` compiles ~4× longer and runs ~40× slower than this (3-segment worm, 400
    steps, R = K = 2).

    Args:
        thetas: (R, P) controllers; directions: (K, P); dts: (R,) steps (s).
        n_steps: static, a multiple of ``record_every``.
        gait: as ``tangent_records`` (default one long smooth-PD march, no pause).

    Returns:
        dict of ``time`` (R, H), ``x`` (R, H), ``dx`` (R, K, H), ``state_norm`` (R, K, H),
        ``blew_up`` (R,) — ``tangent_records``' fields with a leading row axis.
    """
    import jax
    import jax.numpy as jnp

    from snakejax.control.gait import GaitConfig, MarchPause
    from snakejax.model.state import broadcast_state
    from snakejax.physics.kinematics import initial_state
    from snakejax.physics.quantities import center_of_mass
    from snakejax.physics.simulate import simulate

    if gait is None:
        gait = GaitConfig(march_time=1e3, max_pause=1.0, pause="pd", switching="smooth")
    f = system.dtype
    thetas, directions = jnp.asarray(thetas, f), jnp.asarray(directions, f)
    (R, P), K = thetas.shape, directions.shape[0]
    state0 = broadcast_state(initial_state(system), (K, R))
    x0 = center_of_mass(system, state0)[0]  # (K, R)
    dt = jnp.broadcast_to(jnp.asarray(dts, f), (K, R))

    def run(th):  # (K, R, P): row r's controller in every lane of column r
        policy = MarchPause(controller=layout.unflatten(th), muscle_map=system.muscle_map, config=gait)
        traj = simulate(system, state0, policy, dt, n_steps, stride=record_every)
        frames = jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, -3), traj.states)  # (..., H, K, R)
        xs = center_of_mass(system, frames)[0] - x0[None]  # (H, K, R)
        sv = jnp.concatenate([frames.pos, frames.quat, frames.vel, frames.q, frames.qd], axis=0)  # (D, H, K, R)
        return (xs, sv), (traj.states.time[:, 0], jnp.any(traj.blew_up, axis=0))

    th = jnp.broadcast_to(thetas[None], (K, R, P))
    u = jnp.broadcast_to(directions[:, None], (K, R, P))
    prim, tan, (times, blew) = jax.jvp(run, (th,), (u,), has_aux=True)
    norm = jnp.sqrt(jnp.sum(tan[1] * tan[1], axis=0))  # (H, K, R)
    return dict(time=times.T, x=prim[0][:, 0].T, dx=jnp.transpose(tan[0], (2, 1, 0)),
                state_norm=jnp.transpose(norm, (2, 1, 0)), blew_up=blew)


def horizon_diagnostics(ctx, stages, log):
    """Gradient norm / spread vs horizon, dt and stiffness; FTLE (tangent growth)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    import snakejax as sj
    from snakejax import chaos

    s = ctx.settings
    lo, hi = ctx.layout.bounds()
    rng = np.random.default_rng(1)
    k_default = float(sj.ContactParams().stiffness)
    cases = []  # (label, stage, theta rows, dt, stiffness factor)
    for name, th in stages.items():
        cases.append((name, name, th, ctx.settings.dt, 1.0))
    final = stages["final"]
    for dt in s.diag_dts:
        if dt != ctx.settings.dt:
            cases.append((f"dt={dt * 1e3:g} ms", "final", final, dt, 1.0))
    for kf in s.diag_stiffness:
        if kf != 1.0:
            cases.append((f"k×{kf:g}", "final", final, ctx.settings.dt, kf))
    rows_theta, rows_dt, rows_k, rows_case = [], [], [], []
    for ci, (_, _, th, dt, kf) in enumerate(cases):
        pert = th[None] + s.diag_sigma * (hi - lo) * rng.standard_normal((s.diag_samples, len(th)))
        pert[0] = th
        pert = np.clip(pert, lo, hi)
        rows_theta.append(pert)
        rows_dt += [dt] * s.diag_samples
        rows_k += [kf * k_default] * s.diag_samples
        rows_case += [ci] * s.diag_samples
    thetas = np.concatenate(rows_theta)
    period_max = float(thetas[:, -1].max())
    record_every = 5
    dt_min = min(rows_dt)
    n_steps = int(math.ceil(s.diag_periods * period_max / dt_min / record_every)) * record_every
    dirs = chaos.random_directions(jax.random.PRNGKey(2), s.diag_directions, ctx.layout.n_params, dtype=ctx.dtype)
    base = sj.make_system(ctx.spec, dtype=ctx.dtype)

    # One program for every chunk of rows: the contact constants are its argument (each
    # stiffness's ContactParams, as ``make_system`` casts them), the rest of the model is
    # folded in; a chunk of C rows is one batch of C × K lanes.
    def chunk_records(contact, th, dt):
        system = eqx.tree_at(lambda m: m.contact, base, contact)
        return tangent_batch(system, th, dirs, dt, n_steps, record_every, ctx.layout)

    fn = jax.jit(chunk_records)
    t0 = time.perf_counter()
    B = len(thetas)
    C = max(1, ctx.settings.chunk)
    rows_dt, rows_k = np.asarray(rows_dt), np.asarray(rows_k)
    recs = [None] * B
    for k in dict.fromkeys(rows_k.tolist()):  # stiffness groups, in order of first appearance
        contact = sj.make_system(ctx.spec, contact=sj.ContactParams(stiffness=k), dtype=ctx.dtype).contact
        idx = np.flatnonzero(rows_k == k)
        for i in range(0, len(idx), C):
            part = idx[i : i + C]
            padded = np.concatenate([part, np.repeat(part[-1:], C - len(part))])  # the last chunk padded
            r = jax.device_get(fn(contact, jnp.asarray(thetas[padded], ctx.dtype),
                                  jnp.asarray(rows_dt[padded], ctx.dtype)))
            for q, row in enumerate(part):
                recs[row] = {name: v[q] for name, v in r.items()}
    tr = types.SimpleNamespace(**{name: np.stack([rec[name] for rec in recs]) for name in recs[0]})
    log(
        f"tangent sweep: {B} rollouts of {n_steps} steps × {s.diag_directions} directions in {time.perf_counter() - t0:.1f} s"
    )
    fractions = np.arange(1, int(round(4 * s.diag_periods)) + 1) / 4.0
    P = ctx.layout.n_params
    out = []
    for ci, (label, stage, th, dt, kf) in enumerate(cases):
        idx = np.where(np.asarray(rows_case) == ci)[0]
        T = float(th[-1])
        times = tr.time[idx[0]]
        entry = dict(
            label=label,
            stage=stage,
            dt=dt,
            stiffness_factor=kf,
            period=T,
            fractions=fractions.tolist(),
            blew_up=int(np.sum(tr.blew_up[idx])),
        )
        gnorm, relstd, gnorm_center = [], [], []
        for fr in fractions:
            h = fr * T
            j = int(np.clip(np.searchsorted(times, h - 1e-9), 0, len(times) - 1))
            dv = tr.dx[idx][:, :, j] / times[j]  # (n, K): directional derivatives of mean speed
            ok = ~tr.blew_up[idx]
            dv = dv[ok] if ok.any() else dv
            norms = chaos.gradient_norm_estimate(dv, P)
            gnorm.append(float(np.median(norms)))
            gnorm_center.append(float(chaos.gradient_norm_estimate(dv[:1], P)[0]))
            mean = dv.mean(0)
            spread = np.sqrt(np.sum(dv.var(0, ddof=1))) if len(dv) > 1 else float("nan")
            relstd.append(float(spread / max(np.linalg.norm(mean), 1e-30)))
        ftle = [chaos.lyapunov_fit(times, tr.state_norm[i], t_min=0.5 * T, t_max=s.diag_periods * T) for i in idx]
        entry.update(
            gradient_norm=gnorm,
            gradient_norm_center=gnorm_center,
            relative_std=relstd,
            ftle_median=float(np.nanmedian(ftle)),
            ftle=[float(v) for v in ftle],
            log_tangent_t=times[: int(np.searchsorted(times, s.diag_periods * T)) + 1][::4].tolist(),
            log_tangent=np.nanmean(np.log(np.maximum(tr.state_norm[idx[0]], 1e-300)), axis=0)[
                : int(np.searchsorted(times, s.diag_periods * T)) + 1
            ][::4].tolist(),
        )
        out.append(entry)
    return dict(
        cases=out,
        sigma=s.diag_sigma,
        samples=s.diag_samples,
        directions=s.diag_directions,
        record_every=record_every,
        n_steps=n_steps,
    )


def cosine_diagnostics(ctx, stages, log):
    """First- vs zeroth-order estimates of ∇F_σ at the stage controllers (ledger run id −1)."""
    import numpy as np

    from snakejax import smoothing

    s = ctx.settings
    lo, hi = ctx.layout.bounds()
    w = hi - lo
    rng = np.random.default_rng(3)
    out = []
    t0 = time.perf_counter()
    for name, th in stages.items():
        for sigma in s.cosine_sigmas:
            nf, nz = s.cosine_fo, s.cosine_zo
            ef = rng.standard_normal((nf // 2, len(th)))
            ef = np.concatenate([ef, -ef])
            pts = th + sigma * w * ef
            inside = (pts > lo) & (pts < hi)
            _, _, g = ctx.ledger.evaluate(np.clip(pts, lo, hi), -1, gradient=True)
            g = g * inside  # chain rule through the clip onto the box
            ez = rng.standard_normal((nz // 2, len(th)))
            ez = np.concatenate([ez, -ez])
            sur, _ = ctx.ledger.evaluate(np.clip(th + sigma * w * ez, lo, hi), -1)
            h = nz // 2
            zterms = ((sur[:h] - sur[h:]) / 2.0)[:, None] * ez[:h] / (sigma * w)
            fo, zo = g.mean(0), zterms.mean(0)
            cos = lambda a, b: float(np.asarray(smoothing.cosine(a, b)))  # noqa: E731
            half_z = max(1, h // 2)
            # split halves keep antithetic pairs together for FO (rows i and i + nf/2)
            fa = np.concatenate([g[: nf // 4 or 1], g[nf // 2 : nf // 2 + (nf // 4 or 1)]]).mean(0)
            fb = np.concatenate([g[nf // 4 or 1 : nf // 2], g[nf // 2 + (nf // 4 or 1) :]]).mean(0) if nf >= 4 else fa
            za, zb = zterms[:half_z].mean(0), zterms[half_z:].mean(0) if h > 1 else zterms[:1].mean(0)
            out.append(
                dict(
                    stage=name,
                    sigma=sigma,
                    cos_fo_zo=cos(fo, zo),
                    cos_fo_halves=cos(fa, fb) if nf >= 4 else float("nan"),
                    cos_zo_halves=cos(za, zb) if h > 1 else float("nan"),
                    fo_norm=float(np.linalg.norm(fo)),
                    zo_norm=float(np.linalg.norm(zo)),
                    fo_relative_std=float(np.sqrt(np.sum(g.var(0, ddof=1)) / nf) / max(np.linalg.norm(fo), 1e-30)),
                    zo_relative_std=float(np.sqrt(np.sum(zterms.var(0, ddof=1)) / h) / max(np.linalg.norm(zo), 1e-30))
                    if h > 1
                    else float("nan"),
                    fo_cost_forward_passes=nf * ctx.gradient_factor,
                    zo_cost_forward_passes=nz,
                )
            )
    log(f"estimator cosines in {time.perf_counter() - t0:.1f} s")
    return out


def original_objective(quick: bool):
    """The original's objective (hard switching, constant-torque pause, 3 cycles of 3 s + at
    most 2 s), or with ``quick`` one cycle of 1 s + 0.5 s of the original's gait."""
    from snakejax.control.gait import GaitConfig
    from snakejax.task.objective import ObjectiveConfig

    if quick:
        return "the original's gait, 1 cycle of 1 s + 0.5 s", ObjectiveConfig(GaitConfig(march_time=1.0, max_pause=0.5), 1)
    return "the original's objective (3 cycles, 15 s)", ObjectiveConfig()


def transfer_scores(per_seed, spec, layout, quick, dt, log):
    """Score every run's best controller on the original's objective (does the short-horizon
    optimum transfer?).  Adds ``original_score`` to each ``per_seed`` entry; returns the label."""
    import numpy as np

    from snakejax.engine.evaluate import evaluate

    label, cfg = original_objective(quick)
    names = [m for m in per_seed if len(per_seed[m]["best_theta"])]
    thetas = np.concatenate([np.asarray(per_seed[m]["best_theta"], float) for m in names])
    ok = np.all(np.isfinite(thetas), axis=1)
    lo, hi = layout.bounds()
    t0 = time.perf_counter()
    out = evaluate(np.clip(np.where(ok[:, None], thetas, 0.5), lo, hi), spec=spec, layout=layout, config=cfg, dt=dt,
                   dtype="float32")
    scores = np.where(ok, np.asarray(out.score, float), np.nan)
    i = 0
    for m in names:
        n = len(per_seed[m]["best_theta"])
        per_seed[m]["original_score"] = scores[i : i + n].tolist()
        i += n
    log(f"scored {len(thetas)} best controllers on {label} in {time.perf_counter() - t0:.1f} s")
    return label



def slice_diagnostics(ctx, theta, log):
    """1-D slices of the objective along random directions, float64."""
    import numpy as np

    from snakejax import chaos
    from snakejax.engine.evaluate import evaluate

    s = ctx.settings
    rng = np.random.default_rng(4)
    dirs = rng.standard_normal((s.slice_directions, len(theta)))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    objectives = [("comparison objective (%s)" % ctx.settings.task, ctx.config, "score")]
    objectives.append((*original_objective(quick=not s.original_full), "score"))
    scales = np.asarray(s.slice_scales)
    out = []
    for label, cfg, field in objectives:
        t0 = time.perf_counter()
        offsets = np.concatenate([[0.0], scales, -scales])
        pts = chaos.slice_points(theta, dirs, offsets).reshape(-1, len(theta))
        dense_off = np.concatenate([np.linspace(-d, d, s.slice_dense_points) for d in s.slice_dense])
        dense = chaos.slice_points(theta, dirs[:1], dense_off).reshape(-1, len(theta))
        allpts = np.concatenate([pts, dense])
        res = evaluate(
            allpts,
            spec=ctx.spec,
            config=cfg,
            layout=ctx.layout,
            dt=ctx.settings.dt,
            dtype="float64",
            validate=False,
            chunk_size=max(2, ctx.settings.chunk),
        )
        v = np.asarray(getattr(res, field), float)
        n1 = len(pts)
        vals = v[:n1].reshape(len(dirs), len(offsets))
        center = vals[:, 0]
        diffs = np.abs(vals[:, 1:] - center[:, None])  # (D, 2·len(scales))
        ns = len(scales)
        d_abs = np.maximum(diffs[:, :ns], diffs[:, ns:])  # worst of ± at each scale
        dense_vals = v[n1:].reshape(len(s.slice_dense), s.slice_dense_points)
        out.append(
            dict(
                label=label,
                field=field,
                center=center.tolist(),
                scales=scales.tolist(),
                abs_change=d_abs.tolist(),
                dense_scales=list(s.slice_dense),
                dense_offsets=[np.linspace(-d, d, s.slice_dense_points).tolist() for d in s.slice_dense],
                dense_values=dense_vals.tolist(),
                seconds=time.perf_counter() - t0,
                fell=int(np.sum(np.asarray(res.fell))),
                blew_up=int(np.sum(np.asarray(res.blew_up))),
            )
        )
        log(f"slices of {label}: {len(allpts)} float64 rollouts in {time.perf_counter() - t0:.1f} s")
    return out

