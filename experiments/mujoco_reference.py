"""Score controller files in MuJoCo and ODE beside snakejax: the outside engines as the judge.

For every controller (``LABEL=PATH`` or a preset; default: every file in
``docs/controllers/``), the nominal controller and ``--copies`` − 1 nudged copies (parameters +
``--nudge-scale`` × range × N(0, 1), seed ``--seed``) are scored on the 15-s objective by
snakejax (:func:`snakejax.evaluate`, on the body the file records) and by MuJoCo
(:func:`snakejax.task.witness.mujoco_evaluate`: the same worm with MuJoCo's box–box
self-collision, joint-limit constraint and contact, driven every step by snakejax's own gait
code) with each contact model of ``--contacts`` (``default``: MuJoCo's default soft contact;
``stiff``: a 5-ms contact time constant), and by ODE at ``--ode-dt`` (1 ms;
:func:`snakejax.witness.ode.ode_evaluate`: box–box self-collision, ODE's stops and LCP solver;
left out with one line where libode is missing, or with ``--no-ode``).  The ground is ``--terrain`` (flat, ``--slope S``, or
bumps: MuJoCo and ODE each get a height field sampled from the same field, seed ``--terrain-seed``).

Rows go to ``scores.csv`` in ``--out`` as each (controller, engine) finishes, so a killed run
resumes where it stopped; ``summary.json`` holds, per controller and engine, the mean, std and
the ratio of the mean to snakejax's, with the settings, and ``table.md`` the same as a markdown
table.  Prints a table.

    python experiments/mujoco_reference.py [--controllers LABEL=PATH ...] [--copies 32]
        [--contacts default,stiff] [--slope S | --terrain bumps] [--quick] [--out DIR]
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

COLUMNS = ("controller", "terrain", "engine", "copy", "score", "speed", "fell", "blew_up", "completed", "max_roll_deg",
           "heading_error_deg")


def _rows(label, terrain, engine, out) -> list[dict]:
    cols = {k: np.atleast_1d(np.asarray(getattr(out, k))) for k in
            ("score", "speed", "fell", "blew_up", "completed", "max_roll", "heading_error")}
    return [dict(controller=label, terrain=terrain, engine=engine, copy=i, score=float(cols["score"][i]),
                 speed=float(cols["speed"][i]), fell=bool(cols["fell"][i]), blew_up=bool(cols["blew_up"][i]),
                 completed=bool(cols["completed"][i]), max_roll_deg=math.degrees(float(cols["max_roll"][i])),
                 heading_error_deg=math.degrees(float(cols["heading_error"][i])))
            for i in range(cols["score"].size)]


def summarise(rows: list[dict]) -> dict:
    """Per controller and engine: mean, std, fallen and blown-up copies, ratio to snakejax."""
    out: dict = {}
    for r in rows:
        e = out.setdefault(r["controller"], {}).setdefault(r["engine"], {"scores": [], "fell": 0, "blew_up": 0})
        e["scores"].append(common.num(r["score"]))
        e["fell"] += r["fell"] in (True, "1")
        e["blew_up"] += r["blew_up"] in (True, "1")
    for engines in out.values():
        for e in engines.values():
            s = np.asarray(e.pop("scores"))
            e.update(copies=int(s.size), mean=float(s.mean()), std=float(s.std(ddof=1)) if s.size > 1 else math.nan,
                     min=float(s.min()))
        base = engines.get("snakejax", {}).get("mean")
        for name, e in engines.items():
            e["ratio_to_snakejax"] = e["mean"] / base if base and name != "snakejax" else None
    return out


ENGINE_NAMES = {"snakejax": "snakejax", "mujoco_default": "MuJoCo default", "mujoco_stiff": "MuJoCo stiff",
                "ode": "ODE 1 ms"}


def markdown_table(table: dict) -> str:
    """The summary as a markdown table: one row per controller, mean ± std per engine, the ratio
    to snakejax in brackets."""
    engines = [e for e in ENGINE_NAMES if any(e in per for per in table.values())]
    lines = ["| gait | " + " | ".join(ENGINE_NAMES[e] for e in engines) + " |", "|---" * (len(engines) + 1) + "|"]
    for label, per in table.items():
        cells = []
        for e in engines:
            v = per.get(e)
            if v is None:
                cells.append("")
                continue
            ratio = "" if v["ratio_to_snakejax"] is None else f" ({100 * v['ratio_to_snakejax']:.0f} %)"
            fell = f", {v['fell']} fell" if v["fell"] else ""
            cells.append(f"{v['mean']:+.2f} ± {v['std']:.2f}{ratio}{fell}")
        lines.append(f"| `{label}` | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", nargs="*", default=None, help="LABEL=PATH or preset names (default: docs/controllers)")
    ap.add_argument("--copies", type=int, default=32, help="copies: the nominal and copies-1 nudged (default 32)")
    ap.add_argument("--nudge-scale", type=float, default=1e-4, help="nudge size, fraction of each range (1e-4)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the nudges (default 0)")
    ap.add_argument("--contacts", default="default,stiff", help="MuJoCo contact models, comma-separated")
    ap.add_argument("--dt", type=float, default=5e-4, help="step of both engines, s (default 5e-4)")
    ap.add_argument("--integrator", default="implicitfast", help="MuJoCo integrator (default implicitfast)")
    ap.add_argument("--no-self-collision", action="store_true", help="the witnesses' segments pass through each other")
    ap.add_argument("--ode-dt", type=float, default=1e-3, help="ODE's step, s (default 1e-3)")
    ap.add_argument("--no-ode", action="store_true", help="leave ODE out")
    ap.add_argument("--terrain", choices=("flat", "slope", "bumps"), default=None)
    ap.add_argument("--slope", type=float, default=0.0)
    ap.add_argument("--terrain-seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="the short objective, 2 copies, the first controller only")
    ap.add_argument("--out", default="results/mujoco_reference")
    args = ap.parse_args(argv)
    if args.copies < 1:
        raise SystemExit(f"--copies must be a positive integer, got {args.copies}")
    common.setup_jax(x64=True)
    import snakejax as sj
    from snakejax.model.terrain import make_terrain
    from snakejax.witness import CONTACTS, MujocoSetup, mujoco_evaluate, ode

    contacts = [c for c in args.contacts.split(",") if c]
    for c in contacts:
        if c not in CONTACTS:
            raise SystemExit(f"--contacts: {c!r} is not one of {list(CONTACTS)}")
    kind = args.terrain or ("slope" if args.slope else "flat")
    terrain = make_terrain(kind, args.slope, seed=args.terrain_seed) if kind == "bumps" else make_terrain(kind, args.slope)
    terrain_label = f"{kind} slope {args.slope:g}" + (f" seed {args.terrain_seed}" if kind == "bumps" else "")
    out_dir = pathlib.Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    items = args.controllers or [f"{p.stem}={p}" for p in sorted((common.ROOT / "docs" / "controllers").glob("*.json"))]
    config = common.objective_config(quick=args.quick)
    if args.quick:
        args.copies, items = min(args.copies, 2), items[:1]
    csv_path = out_dir / "scores.csv"
    common.repair_csv(csv_path, COLUMNS)
    done = {(r["controller"], r["terrain"], r["engine"]) for r in common.read_csv(csv_path)}
    t_start = time.time()
    ode_reason = None if args.no_ode else ode.ode_unavailable()
    use_ode = not args.no_ode and ode_reason is None
    if ode_reason and not args.no_ode:
        print(f"ODE left out: {ode_reason}")
    for label, saved in common.controllers_from_args(items):
        thetas = common.nudged(saved.params, saved.layout, args.nudge_scale, args.copies, seed=args.seed)
        if (label, terrain_label, "snakejax") not in done:
            out = sj.evaluate(thetas, spec=saved.spec, layout=saved.layout, terrain=terrain, dt=args.dt, config=config)
            common.append_csv(_rows(label, terrain_label, "snakejax", out), csv_path, COLUMNS)
        for contact in contacts:
            engine = f"mujoco_{contact}"
            if (label, terrain_label, engine) in done:
                continue
            setup = MujocoSetup(contact=contact, integrator=args.integrator, dt=args.dt,
                                self_collision=not args.no_self_collision)
            t0 = time.time()
            out = mujoco_evaluate(thetas, spec=saved.spec, layout=saved.layout, terrain=terrain, config=config,
                                  setup=setup)
            common.append_csv(_rows(label, terrain_label, engine, out), csv_path, COLUMNS)
            print(f"{label} {engine}: {np.mean(out.score):+.3f} ({time.time() - t0:.0f} s)", flush=True)
        if use_ode and (label, terrain_label, "ode") not in done:
            t0 = time.time()
            out = ode.ode_evaluate(thetas, spec=saved.spec, layout=saved.layout, terrain=terrain, config=config,
                                   setup=ode.OdeSetup(dt=args.ode_dt, self_collision=not args.no_self_collision))
            common.append_csv(_rows(label, terrain_label, "ode", out), csv_path, COLUMNS)
            print(f"{label} ode: {np.mean(out.score):+.3f} ({time.time() - t0:.0f} s)", flush=True)
    rows = [r for r in common.read_csv(csv_path) if r["terrain"] == terrain_label]
    table = summarise(rows)
    import mujoco

    from snakejax.kernel import build

    summary = dict(
        command="python experiments/mujoco_reference.py " + " ".join(sys.argv[1:] if argv is None else argv),
        terrain=terrain_label, copies=args.copies, nudge_scale=args.nudge_scale, seed=args.seed, dt=args.dt,
        objective="quick" if args.quick else "15-s (3 cycles of 3-s march + up to 2-s pause)",
        mujoco=dict(version=mujoco.__version__, integrator=args.integrator,
                    self_collision=not args.no_self_collision, joint_ranges=True,
                    contacts={c: CONTACTS[c] for c in contacts}),
        ode=None if not use_ode else dict(dt=args.ode_dt, self_collision=not args.no_self_collision, stops=True,
                                          contact="snakejax's spring-dampers as ERP/CFM", solver="dWorldStep",
                                          messages=ode.solver_messages()),
        machine=dict(cpu=build.cpu_model(), vector_isa=build.vector_isa()),
        wall_s=time.time() - t_start,
        controllers=table,
    )
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out_dir / "table.md").write_text(markdown_table(table))
    engines = ["snakejax"] + [f"mujoco_{c}" for c in contacts] + (["ode"] if use_ode else [])
    print(f"{'controller':28s}" + "".join(f"{e:>24s}" for e in engines))
    for label, per in table.items():
        cells = []
        for e in engines:
            v = per.get(e)
            cells.append("" if v is None else f"{v['mean']:+.2f} ± {v['std']:.2f}"
                         + ("" if v["ratio_to_snakejax"] is None else f" ({100 * v['ratio_to_snakejax']:.0f} %)"))
        print(f"{label:28s}" + "".join(f"{c:>24s}" for c in cells))
    return summary


if __name__ == "__main__":
    main()
