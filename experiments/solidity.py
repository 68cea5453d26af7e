"""Is a gait's worm solid?  Overlap between segments and joint-stop excess along the scored rollout.

For every controller (``LABEL=PATH`` or a preset; default: ``lee2009`` and every file in
``docs/controllers/``), the scored rollout of the nominal controller and of ``--copies`` nudged
copies (parameters + ``--nudge-scale`` × range × N(0, 1), seed ``--seed``) is recorded every
``--frame-dt`` seconds and audited by :func:`snakejax.task.solidity.audit` (numpy separating
axes, independent of the engine's collision code).  Each controller is scored on the body it
records (its spec), and, with ``--solid``, also on the solid worm (:meth:`snakejax.WormSpec.solid`).

Writes ``solidity.csv`` (one row per controller, body and copy) and ``summary.json`` (per
controller and body: the largest overlap, stop excess and overlapping fraction of frames over the
copies, whether every copy was solid, the score's mean and std) to ``--out``; prints a table.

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
    from snakejax.engine.evaluate import evaluate_trajectory
    from snakejax.task import solidity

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
        copies = common.nudged(saved.params, saved.layout, args.nudge_scale, args.copies + 1, args.seed)
        bodies = [("own", saved.spec)]
        if args.solid:
            # The fields in which WormSpec.solid() differs from the default body, put on this spec.
            solid_body, plain = sj.WormSpec.solid(), sj.WormSpec()
            body = {f.name: getattr(solid_body, f.name) for f in dataclasses.fields(plain)
                    if getattr(solid_body, f.name) != getattr(plain, f.name)}
            solid = dataclasses.replace(saved.spec, **body)
            if solid != saved.spec:
                bodies.append(("solid", solid))
        for body, spec in bodies:
            mine = []
            for c, theta in enumerate(copies):
                system, outcome, frames = evaluate_trajectory(theta, spec=spec, layout=saved.layout, config=config,
                                                                 frame_dt=args.frame_dt)
                a = solidity.audit(system, frames)
                row = {"controller": label, "body": body, "copy": c, "score": float(outcome.score), **a}
                mine.append(row)
                print(f"{label:24s} {body:5s} copy {c}: score {row['score']:+.3f}  overlap {a['max_overlap']:.3f} "
                      f"({a['overlap_frames']:.0%} of frames)  stop excess {a['max_stop_excess_deg']:.1f} deg  "
                      f"{'solid' if a['solid'] else 'NOT solid'}", flush=True)
            rows += mine
            scores = [r["score"] for r in mine]
            summary.setdefault(label, {})[body] = {
                "solid": all(r["solid"] for r in mine), "copies": len(mine),
                **{k: max(r[k] for r in mine) for k in ("max_overlap", "max_stop_excess_deg", "overlap_frames")},
                "score_mean": float(np.mean(scores)), "score_std": float(np.std(scores)),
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
