"""Re-measure the README's headline rows: every shipped gait, nominal and 15 nudged copies, and its checks.

    python experiments/headline.py [--out results/headline.jsonl] [--nudges 15] [--controllers A,B,...]

For ``lee2009`` and every controller file in ``docs/controllers/`` it runs ``snakejax evaluate
--controller C [--slope|--dt|--stiffness ...] --nudges 15 --json`` (the CLI's own code path, in
one process, so the numbers are the CLI's) on flat ground, slopes 0.1 and 0.2, and the two model
checks (:data:`CHECKS`) on the gait's home terrain: half the default step (dt = 0.25 ms) and
twice the contact stiffness.  One JSON line per row, with the commit it ran on, goes to ``--out``.

A gait whose expected speed (the nudged mean) moves by more than :data:`TOLERANCE` (20 %) under
either check exploits the discretisation or the contact model rather than crawling: the table
printed at the end (and written next to ``--out`` as ``.md``) says so per gait.  A gait's home
terrain is flat, or slope 0.2 for the files whose name starts with ``slope02``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import pathlib
import subprocess
import time

from snakejax.cli.defaults import DEFAULT_DT, STIFFNESS

ROOT = pathlib.Path(__file__).resolve().parents[1]
TOLERANCE = 0.20
"""Largest relative change of the expected speed under dt/2 or 2× stiffness for a gait to count."""
TERRAINS = {"flat": [], "slope 0.1": ["--slope", "0.1"], "slope 0.2": ["--slope", "0.2"]}
"""Row label → extra ``snakejax evaluate`` flags."""
CHECKS = {"dt/2": ["--dt", f"{DEFAULT_DT / 2:g}"], "2x stiffness": ["--stiffness", f"{2 * STIFFNESS:g}"]}
"""The model checks, each made on the gait's home terrain."""


def variants(ctrl: str) -> dict[str, list[str]]:
    """The rows of one gait: the terrains, then the checks on its home terrain."""
    return {**TERRAINS, **{k: TERRAINS[home(ctrl)] + v for k, v in CHECKS.items()}}


def controllers() -> list[str]:
    """``lee2009`` then every shipped controller file (paths relative to the repository)."""
    return ["lee2009", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs" / "controllers").glob("*.json"))]


def home(ctrl: str) -> str:
    """The terrain a gait is judged on: slope 0.2 for the slope-trained files, else flat."""
    return "slope 0.2" if pathlib.Path(ctrl).name.startswith("slope02") else "flat"


def checks(rows: dict[str, dict], ctrl: str) -> dict:
    """The two model checks of one gait: its expected speed on its home terrain, at dt/2 and
    with 2× stiffness, the relative changes and the verdict."""
    nd = rows[home(ctrl)]["nudged"]
    base = nd["mean"]
    out = dict(controller=ctrl, home=home(ctrl), expected=base)
    # a gait that does not move (expected within 2 standard errors of 0) has no speed to keep
    out["moves"] = abs(base) > 2 * nd["std"] / max(1, nd["count"] - nd.get("blew_up", 0)) ** 0.5
    ok = True
    for label in CHECKS:
        v = rows[label]["nudged"]["mean"]
        change = (v - base) / abs(base) if base else float("inf")
        out[label] = v
        out[f"{label} change"] = change
        ok &= abs(change) <= TOLERANCE
    out["survives"] = bool(ok)
    return out


def table(verdicts: list[dict]) -> str:
    lines = ["| gait | terrain | expected | at dt/2 | with 2× stiffness | verdict |", "|---|---|---|---|---|---|"]
    for v in verdicts:
        lines.append(
            f"| `{pathlib.Path(v['controller']).stem}` | {v['home']} | {v['expected']:+.2f} | {v['dt/2']:+.2f} ({v['dt/2 change']:+.0%}) "
            f"| {v['2x stiffness']:+.2f} ({v['2x stiffness change']:+.0%}) | "
            + ("does not move: nothing to keep" if not v["moves"] else "within 20 %" if v["survives"]
               else "**moves > 20 %: a model artefact, not a gait**") + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    from snakejax.cli import main as cli

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/headline.jsonl", help="JSON lines, appended (default results/headline.jsonl)")
    p.add_argument("--nudges", type=int, default=15, help="nudged copies per row (default 15)")
    p.add_argument("--controllers", default=None, help="comma-separated (default lee2009 and docs/controllers/*.json)")
    p.add_argument("--table-only", action="store_true", help="redraw the table from the rows already in --out")
    args = p.parse_args(argv)
    if args.table_only:
        recs: dict[str, dict[str, dict]] = {}
        for line in pathlib.Path(args.out).read_text().splitlines():
            r = json.loads(line)
            recs.setdefault(r["controller_arg"], {})[r["row"]] = r
        text = table([checks(rows, ctrl) for ctrl, rows in recs.items()])
        pathlib.Path(args.out).with_suffix(".md").write_text(text + "\n")
        print(text)
        return 0
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=ROOT).stdout.strip()
    verdicts = []
    with out.open("a") as fh:
        for ctrl in args.controllers.split(",") if args.controllers else controllers():
            rows = {}
            for label, extra in variants(ctrl).items():
                buf = io.StringIO()
                t0 = time.perf_counter()
                with contextlib.redirect_stdout(buf):
                    cli(["evaluate", "--controller", ctrl, *extra, "--nudges", str(args.nudges), "--json"])
                rec = json.loads(buf.getvalue().strip().splitlines()[-1])
                rec.update(row=label, controller_arg=ctrl, args=" ".join(extra), commit=commit,
                           seconds=round(time.perf_counter() - t0, 1))
                fh.write(json.dumps(rec) + "\n")
                print(f"{ctrl:45s} {label:13s} nominal {rec['score']:+.3f}  nudged {rec['nudged']['mean']:+.3f} "
                      f"± {rec['nudged']['std']:.3f}", flush=True)
                rows[label] = rec
            verdicts.append(checks(rows, ctrl))
    text = table(verdicts)
    out.with_suffix(".md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
