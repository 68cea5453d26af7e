"""Which contact property an outside engine's score depends on: one gait under snakejax's model
variations and under MuJoCo's contact settings, side by side.

The same ``--copies`` nudged copies of one controller (nudge 1e-4 of each range, ``--seed``)
are scored

* in snakejax (the fused kernel, the controller's own body) under single-factor model
  variations (:class:`snakejax.model.variation.ModelVariation`: ground stiffness with the
  damping ratio kept, damping, friction, segment mass, torque), a tangential spring a
  thousandth of the normal one, velocity-regularised friction (ε = 0.3 length/s) and a softer
  segment contact (a tenth of :class:`~snakejax.model.system.SelfContact`'s spring); and
* in MuJoCo (the project's MJCF export with self-collision and joint ranges, implicitfast,
  dt 0.5 ms) under its default contact and variations of it: the stiff contact (5 ms), the
  ground at the default time constant but segment–segment contact stiff, stiff joint limits,
  a harder impedance (``solimp`` 0.99), a 10-ms time constant, the elliptic friction cone
  (with ``impratio`` 10), the Euler integrator and half the step.

Each row is the mean and standard deviation of the copies' 15-s scores, and its ratio to
snakejax's nominal mean.  Writes ``contact_probe.json`` (rows, command, machine) to ``--out``.

    python experiments/contact_probe.py [--controller docs/controllers/solid_wave_flat_seed1.json]
        [--copies 8] [--seed 7] [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import common  # noqa: E402

SNAKEJAX_ROWS = [  # label, variation factors (stiffness, damping, friction, mass, torque), contact, self contact
    ("nominal", None, None, None),
    ("ground stiffness x0.2", (0.2, 0.2 ** 0.5, 1, 1, 1), None, None),
    ("ground stiffness x0.02", (0.02, 0.02 ** 0.5, 1, 1, 1), None, None),
    ("ground damping x4", (1, 4, 1, 1, 1), None, None),
    ("friction x0.5", (1, 1, 0.5, 1, 1), None, None),
    ("segment mass x1.2", (1, 1, 1, 1.2, 1), None, None),
    ("torque x0.8", (1, 1, 1, 1, 0.8), None, None),
    ("tangential spring x0.001", None, dict(tangential_stiffness=5.0), None),
    ("velocity friction eps 0.3", None, dict(friction_model="velocity", velocity_eps=0.3), None),
    ("segment contact spring x0.1", None, None, 0.1),
]

MUJOCO_ROWS = [  # label, setup fields, geom solref (segments, ground), joint solref, solimp, cone, impratio
    ("default", {}, None, None, None, None, None),
    ("stiff (5 ms)", dict(contact="stiff"), None, None, None, None, None),
    ("ground default, segments stiff", {}, ((0.005, 1.0), (0.035, 1.0)), None, None, None, None),
    ("stiff joint limits", {}, None, (0.005, 1.0), None, None, None),
    ("solimp 0.99", {}, None, None, (0.99, 0.99), None, None),
    ("time constant 10 ms", {}, ((0.01, 1.0), (0.01, 1.0)), None, None, None, None),
    ("elliptic cone", {}, None, None, None, 1, None),
    ("elliptic cone, impratio 10", {}, None, None, None, 1, 10.0),
    ("Euler", dict(integrator="Euler"), None, None, None, None, None),
    ("dt 0.25 ms", dict(dt=2.5e-4), None, None, None, None, None),
]
"""Geom ``solref`` pairs are (segments, ground): MuJoCo mixes the two geoms' values of a contact
(equal weights), so segments at 5 ms and the ground at 35 ms give ground contacts of 20 ms."""


def snakejax_rows(saved, thetas, config, n_steps, settings=SNAKEJAX_ROWS):
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import snakejax as sj

    rows = []
    for label, factors, contact, self_scale in settings:
        t0 = time.perf_counter()
        if self_scale is None:
            c = sj.ContactParams() if contact is None else sj.ContactParams(**contact)
            out = sj.evaluate(thetas, spec=saved.spec, layout=saved.layout, config=config, n_steps=n_steps,
                              contact=c, variation=None if factors is None else np.asarray(factors, float))
        else:  # the segment contact law is not a runtime input: the JAX engine with a changed System
            sc = sj.SelfContact()
            law = sj.SelfContact(stiffness=float(sc.stiffness) * self_scale,
                                 damping=float(sc.damping) * self_scale ** 0.5)
            system = sj.make_system(saved.spec, dtype="float32", self_contact=law)
            fn = jax.jit(lambda th, s=system: sj.rollout(s, th, jnp.float32(sj.DEFAULT_DT), n_steps,
                                                         layout=saved.layout, config=config))
            out = fn(jnp.asarray(thetas, jnp.float32))
            out = eqx.filter(out, eqx.is_array)
        rows.append(dict(engine="snakejax", setting=label, **_stats(out), seconds=time.perf_counter() - t0))
        print(_line(rows[-1]), flush=True)
    return rows


def mujoco_rows(saved, thetas, config, n_steps_at, settings=MUJOCO_ROWS):
    from snakejax.witness.loop import witness_evaluate
    from snakejax.witness.mujoco import MujocoEngine, MujocoSetup

    rows = []
    for label, fields, geom, joint, solimp, cone, impratio in settings:
        setup = MujocoSetup(**fields)

        def make(ground, copies, setup=setup, geom=geom, joint=joint, solimp=solimp, cone=cone, impratio=impratio):
            engine = MujocoEngine(saved.spec, ground, 1.0, setup, copies)
            m = engine.model
            if geom is not None:
                for g in range(m.ngeom):
                    m.geom_solref[g] = geom[1] if m.geom_bodyid[g] == 0 else geom[0]
            if joint is not None:
                m.jnt_solref[:] = joint
            if solimp is not None:
                m.geom_solimp[:, :2] = solimp
            if cone is not None:
                m.opt.cone = cone
            if impratio is not None:
                m.opt.impratio = impratio
            return engine

        t0 = time.perf_counter()
        out = witness_evaluate(make, thetas, spec=saved.spec, layout=saved.layout, config=config,
                               n_steps=n_steps_at(setup.dt))
        rows.append(dict(engine="mujoco", setting=label, **_stats(out), seconds=time.perf_counter() - t0))
        print(_line(rows[-1]), flush=True)
    return rows


def _stats(out) -> dict:
    sc, fell = np.asarray(out.score, float), np.asarray(out.fell)
    ok = ~np.asarray(out.blew_up)
    return dict(copies=int(sc.size), mean=float(sc[ok].mean()) if ok.any() else None,
                std=float(sc[ok].std()) if ok.any() else None, fell=int(fell.sum()), blew_up=int((~ok).sum()))


def _line(row) -> str:
    m = "n/a" if row["mean"] is None else f"{row['mean']:+.3f} ± {row['std']:.3f}"
    return f"{row['engine']:9s} {row['setting']:34s} {m}  fell {row['fell']}  ({row['seconds']:.0f} s)"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="docs/controllers/solid_wave_flat_seed1.json")
    ap.add_argument("--copies", type=int, default=8)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--quick", action="store_true",
                    help="the short objective, 1 copy, two settings per engine (a smoke test: the numbers mean little)")
    ap.add_argument("--out", default="results/contact_probe")
    args = ap.parse_args(argv)
    if args.copies < 1:
        raise SystemExit(f"--copies must be >= 1, got {args.copies}")
    out_dir = pathlib.Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    common.setup_jax()

    import snakejax as sj
    from snakejax.kernel import build

    saved = sj.load_controller(args.controller)
    copies = 1 if args.quick else args.copies
    thetas = common.nudged(saved.params, saved.layout, 1e-4, copies, seed=args.seed)
    config = common.objective_config(quick=args.quick)
    rows_used = 2 if args.quick else None

    def n_steps_at(dt):
        return sj.horizon_steps(config, dt)

    t0 = time.perf_counter()
    rows = snakejax_rows(saved, thetas, config, n_steps_at(sj.DEFAULT_DT), SNAKEJAX_ROWS[:rows_used])
    rows += mujoco_rows(saved, thetas, config, n_steps_at, MUJOCO_ROWS[:rows_used])
    base = rows[0]["mean"]
    for r in rows:
        r["ratio_to_snakejax"] = None if r["mean"] is None or not base else r["mean"] / base
    summary = dict(command="python experiments/contact_probe.py " + " ".join(argv if argv is not None else sys.argv[1:]),
                   controller=args.controller, copies=copies, seed=args.seed, nudge_scale=1e-4,
                   objective="quick" if args.quick else "15-s", rows=rows,
                   machine=dict(cpu=build.cpu_model(), vector_isa=build.vector_isa()),
                   wall_s=time.perf_counter() - t0)
    (out_dir / "contact_probe.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"wrote {out_dir / 'contact_probe.json'}")
    return summary


if __name__ == "__main__":
    main()
