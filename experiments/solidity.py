"""Is a gait's worm solid?  Overlap between segments and joint-stop excess along the scored rollout.

For every controller (``LABEL=PATH`` or a preset; default: ``lee2009`` and every file in
``docs/controllers/``), the scored rollout of the nominal controller and of ``--copies`` nudged
copies (parameters + ``--nudge-scale`` × range × N(0, 1), seed ``--seed``) is recorded every
``--frame-dt`` seconds and audited by :func:`snakejax.task.solidity.audit` (numpy separating
axes, independent of the engine's collision code).  Each controller is scored on the body it
records (its spec), and, with ``--solid``, also on the solid worm (:meth:`snakejax.WormSpec.solid`).

Writes ``solidity.csv`` (one row per controller, body and copy) and ``summary.json`` (per
controller and body: the worst copy) to ``--out``; prints a table.

    python experiments/solidity.py [--controllers LABEL=PATH ...] [--copies 8] [--solid] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import common  # noqa: E402

SOLID_FIELDS = ("self_collision", "stop_law", "limit_stiffness", "limit_damping")
"""The fields of :meth:`snakejax.WormSpec.solid` that ``--solid`` puts on a controller's own spec."""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", nargs="*", default=None, help="LABEL=PATH or preset names")
    ap.add_argument("--copies", type=int, default=8, help="nudged copies besides the nominal (default 8)")
    ap.add_argument("--nudge-scale", type=float, default=1e-4, help="nudge size, fraction of each range (1e-4)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frame-dt", type=float, default=0.01, help="seconds between audited frames (0.01)")
    ap.add_argument("--solid", action="store_true", help="also score each file on the solid worm (WormSpec.solid())")
    ap.add_argument("--quick", action="store_true", help="the short objective, 2 copies, lee2009 only")
    ap.add_argument("--out", default="results/solidity")
    args = ap.parse_args(argv)
    common.setup_jax()
    import snakejax as sj
    from snakejax.task import solidity
    from snakejax.task.evaluate import evaluate_trajectory

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.quick:
        args.copies = min(args.copies, 2)
        names = args.controllers or ["lee2009"]
        config = common.objective_config(quick=True)
    else:
        names = args.controllers or ["lee2009"] + [f"{p.stem}={p}" for p in
                                                    sorted((common.ROOT / "docs" / "controllers").glob("*.json"))]
        config = common.objective_config()
    rows, summary = [], {}
    for item in names:
        label, _, path = item.partition("=")
        saved = sj.resolve_controller(path or label)
        lo, hi = saved.layout.bounds()
        rng = np.random.default_rng(args.seed)
        copies = [saved.params] + [np.clip(saved.params + args.nudge_scale * (hi - lo) * rng.standard_normal(lo.size),
                                           lo, hi) for _ in range(args.copies)]
        bodies = [("own", saved.spec)]
        if args.solid:
            body = sj.WormSpec.solid()
            solid = dataclasses.replace(saved.spec, **{k: getattr(body, k) for k in SOLID_FIELDS})
            if solid != saved.spec:
                bodies.append(("solid", solid))
        for body, spec in bodies:
            worst = None
            for c, theta in enumerate(copies):
                system, outcome, frames = evaluate_trajectory(theta, spec=spec, layout=saved.layout, config=config,
                                                                 frame_dt=args.frame_dt)
                a = solidity.audit(system, frames)
                row = {"controller": label, "body": body, "copy": c, "score": float(outcome.score), **a}
                rows.append(row)
                if worst is None or (a["max_overlap"], a["max_stop_excess_deg"]) > (worst["max_overlap"],
                                                                                     worst["max_stop_excess_deg"]):
                    worst = row
                print(f"{label:24s} {body:5s} copy {c}: score {row['score']:+.3f}  overlap {a['max_overlap']:.3f} "
                      f"({a['overlap_frames']:.0%} of frames)  stop excess {a['max_stop_excess_deg']:.1f} deg  "
                      f"{'solid' if a['solid'] else 'NOT solid'}", flush=True)
            scores = [r["score"] for r in rows if r["controller"] == label and r["body"] == body]
            summary.setdefault(label, {})[body] = {
                "solid": all(r["solid"] for r in rows if r["controller"] == label and r["body"] == body),
                "max_overlap": worst["max_overlap"], "max_stop_excess_deg": worst["max_stop_excess_deg"],
                "overlap_frames": max(r["overlap_frames"] for r in rows if r["controller"] == label and r["body"] == body),
                "score_mean": float(np.mean(scores)), "score_std": float(np.std(scores)), "copies": len(scores),
            }
    common.write_csv(rows, out / "solidity.csv", list(rows[0]))
    (out / "summary.json").write_text(json.dumps({"copies": args.copies, "nudge_scale": args.nudge_scale,
                                                  "overlap_tol": solidity.OVERLAP_TOL,
                                                  "stop_tol_deg": solidity.STOP_TOL_DEG, "controllers": summary},
                                                 indent=1))
    print(f"wrote {out / 'solidity.csv'} and {out / 'summary.json'}")
    return summary


if __name__ == "__main__":
    main()
