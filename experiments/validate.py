"""Measure the simulator's validation figures (the README's validation table).

Each row is one physical check from tests/test_physics.py, measured rather than asserted,
so the README quotes numbers, not pass marks.  Usage::

    python experiments/validate.py [--out results/validation] [--quick]

Writes ``validation.csv`` and ``validation.md`` (a Markdown table) into ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import snakejax as sj  # noqa: E402
from snakejax.model.state import frames  # noqa: E402

F64 = jnp.float64


def zeros(nj):
    return lambda t: jnp.zeros(nj)


def over_time(traj):
    """The recorded states of a one-worm run as one State whose batch axis is time (T,)."""
    return frames(traj.states)


def free_fall(rows):
    system = sj.make_system(dtype=F64)
    s0 = sj.initial_state(system, clearance=50.0)
    errs = {}
    for dt in (2e-3, 1e-3):
        n = int(round(1.0 / dt))
        tr = sj.simulate(system, s0, zeros(9), dt, n, stride=n)
        errs[dt] = abs(float(tr.final.pos[2]) - (float(s0.pos[2]) - 0.5 * 9.81))
    rows.append(("free fall, 1 s, |z − (z0 − g t²/2)| at dt = 2 ms", f"{errs[2e-3]:.3e}", "= g t dt / 2 = 9.81e-03 (first order)"))
    rows.append(("free fall error ratio dt 2 ms / 1 ms", f"{errs[2e-3] / errs[1e-3]:.4f}", "2 (first order)"))


def conservation(rows, quick):
    system = sj.make_system(spec=sj.WormSpec(joint_damping=0.0), gravity=0.0, dtype=F64)
    rng = np.random.default_rng(0)
    s0 = sj.initial_state(system, clearance=100.0, qd=rng.normal(size=9), vel=0.3 * rng.normal(size=6))
    L0, H0 = sj.momentum(system, s0)
    E0 = float(sj.total_energy(system, s0))
    T = 2.0 if quick else 10.0
    for method in ("rk4", "semi_implicit"):
        dt = sj.DEFAULT_DT
        n = int(round(T / dt))
        tr = sj.simulate(system, s0, zeros(9), dt, n, stride=n // 50, method=method)
        # the 50 records as one (T,) batch, in one compiled call
        L, H, E = jax.jit(lambda st: (*sj.momentum(system, st), sj.total_energy(system, st)))(over_time(tr))
        dl = float(jnp.max(jnp.linalg.norm(L - L0[:, None], axis=0)) / jnp.linalg.norm(L0))
        dh = float(jnp.max(jnp.linalg.norm(H - H0[:, None], axis=0)) / jnp.linalg.norm(H0))
        de = float(jnp.max(jnp.abs(E - E0)) / E0)
        rows.append((f"free chain, no gravity, {T:g} s, {method}, dt = {dt * 1e3:g} ms: max rel. linear momentum error", f"{dl:.2e}", "< 1e-6 (rk4)"))
        rows.append((f"  … angular momentum error ({method})", f"{dh:.2e}", "< 1e-6 (rk4)"))
        rows.append((f"  … energy drift ({method})", f"{de:.2e}", "< 1e-3"))


def rest(rows, quick):
    system = sj.make_system(dtype=F64)
    s0 = sj.initial_state(system, clearance=0.01)
    dt = sj.DEFAULT_DT
    T = 3.0 if quick else 10.0
    n = int(round(T / dt))
    tr = sj.simulate(system, s0, zeros(9), dt, n, stride=n // 10)
    drift = np.linalg.norm(np.asarray(tr.states.pos[:, :2] - s0.pos[:2]), axis=1).max()
    rows.append((f"rest on flat ground, {T:g} s: max penetration / side", f"{float(tr.max_depth):.2e}", "< 1e-2"))
    rows.append((f"rest on flat ground, {T:g} s: horizontal drift", f"{drift:.2e}", "< 1e-3"))


def incline(rows, quick):
    mu = 1.0
    for slope in (0.5, 1.2):
        system = sj.make_system(terrain=sj.Plane(slope), dtype=F64)
        s0 = sj.initial_state(system)
        dt = sj.DEFAULT_DT
        n = int(round(5.0 / dt))
        tr = sj.simulate(system, s0, zeros(9), dt, n, stride=n // 50)
        th = np.arctan(slope)
        disp = np.asarray(tr.states.pos - s0.pos) @ np.array([np.cos(th), 0, np.sin(th)])
        t = np.asarray(tr.states.time)
        if slope < mu:
            rows.append((f"passive worm on slope {slope} (< μ = 1), 5 s: creep", f"{np.abs(disp).max():.2e}", "< 1e-2"))
        else:
            late = t > 1.0
            acc = -2 * np.polyfit(t[late], disp[late], 2)[0]
            exp = 9.81 * (np.sin(th) - mu * np.cos(th))
            rows.append((f"slope {slope} (> μ): sliding acceleration vs g(sin θ − μ cos θ) = {exp:.4f}", f"{acc:.4f} ({abs(acc / exp - 1) * 100:.2f}% off)", "within 5%"))


def symmetry(rows):
    system = sj.make_system(dtype=F64)
    s0 = sj.initial_state(system)
    ph = jnp.arange(9) * 0.8
    tr = sj.simulate(system, s0, lambda t: 20.0 * jnp.sin(2 * jnp.pi * t / 0.7 - ph), 2e-3, 1000, stride=10)
    dev = max(
        float(jnp.abs(tr.states.pos[:, 1]).max()),
        float(jnp.abs(tr.states.quat[:, jnp.array([1, 3])]).max()),
    )
    rows.append(("pitch-only torques, 2 s: max |lateral position|, |roll/yaw quaternion part|", f"{dev:.1e}", "< 1e-9"))


def gradient(rows):
    system = sj.make_system(dtype=F64)
    s0 = sj.initial_state(system)
    ph = jnp.arange(9) * 0.8

    def f(a):
        tr = sj.simulate(system, s0, lambda t: a * jnp.sin(2 * jnp.pi * t / 0.7 - ph), 2e-3, 60, stride=60)
        return sj.center_of_mass(system, tr.final)[0]

    f = jax.jit(f)
    g = float(jax.grad(f)(20.0))
    fd = float((f(20.0 + 1e-5) - f(20.0 - 1e-5)) / 2e-5)
    rows.append(("d(COM advance, 0.12 s on ground)/d(amplitude): reverse mode vs central FD, rel. error", f"{abs(g - fd) / abs(fd):.1e}", "< 1e-3"))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/validation")
    p.add_argument("--quick", action="store_true", help="shorter horizons")
    args = p.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[tuple[str, str, str]] = []
    t0 = time.time()
    free_fall(rows)
    conservation(rows, args.quick)
    rest(rows, args.quick)
    incline(rows, args.quick)
    symmetry(rows)
    gradient(rows)
    with open(out / "validation.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["check", "measured", "target"])
        w.writerows(rows)
    md = ["| check | measured | target |", "|---|---|---|"] + [f"| {a} | {b} | {c} |" for a, b, c in rows]
    (out / "validation.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    print(f"\n({time.time() - t0:.0f} s; wrote {out / 'validation.csv'} and {out / 'validation.md'})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
