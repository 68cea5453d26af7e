"""Re-measure the README's headline rows: nominal score and 15 nudged copies of each shipped gait.

    python experiments/headline.py [--out results/headline.jsonl]

Runs ``snakejax evaluate --controller C [--dt|--slope ...] --nudges 15 --json`` for every row,
in one process (the CLI's own code path, so the numbers are the CLI's), and writes one JSON
line per row with the commit it ran on.  Works on any snakejax that has ``snakejax.cli.main``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import pathlib
import subprocess
import time

ROWS = [
    ("lee2009", []), ("lee2009", ["--slope", "0.2"]),
    *[("docs/controllers/default_seed0.json", a) for a in ([], ["--dt", "0.001"], ["--slope", "0.1"], ["--slope", "0.2"])],
    *[("docs/controllers/robust_seed1.json", a) for a in ([], ["--dt", "0.001"], ["--slope", "0.1"], ["--slope", "0.2"])],
    ("docs/controllers/slope02_robust_seed2.json", ["--slope", "0.2"]), ("docs/controllers/slope02_robust_seed2.json", []),
]


def main(argv=None) -> int:
    from snakejax.cli import main as cli

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/headline.jsonl")
    p.add_argument("--nudges", type=int, default=15)
    args = p.parse_args(argv)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    with out.open("a") as fh:
        for ctrl, extra in ROWS:
            buf = io.StringIO()
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(buf):
                cli(["evaluate", "--controller", ctrl, *extra, "--nudges", str(args.nudges), "--json"])
            rec = json.loads(buf.getvalue().strip().splitlines()[-1])
            rec.update(args=" ".join(extra), commit=commit, seconds=round(time.perf_counter() - t0, 1))
            fh.write(json.dumps(rec) + "\n")
            print(json.dumps(rec), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
