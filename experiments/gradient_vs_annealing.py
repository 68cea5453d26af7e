"""Can gradients learn the gait faster than annealing, and where does chaos defeat them?

    python experiments/gradient_vs_annealing.py [--out results/gradient_vs_annealing] [--quick]
        [--seeds 10] [--budget 200] [--task short|long] [--methods a,b,...]
    python experiments/gradient_vs_annealing.py --report-only --out DIR [--add-transfer]

The command-line entry of the study in ``experiments/gva/`` (read ``gva/__init__.py`` for the
protocol and the outputs): ``gva.methods`` is the method table (each a method of
``snakejax.search.optimize.METHODS`` with its hyperparameter grid), ``gva.runner`` the tuning
and test runs through one ledger and the diagnostics, ``gva.report`` the tables (CSV,
markdown; each records the git commit, whether the tree was dirty, and the engine), the
figures and ``verdict.md``.  Equal budgets in simulated steps, ``--allowance`` (3)
configurations per method tuned on separate seeds, ``--seeds`` (10) test seeds, IQM and
median with bootstrap 95% intervals.

``--quick`` runs the whole pipeline in minutes (2 seeds, 1 tuning seed, allowance 2, tiny
budgets, short diagnostics) and writes every file; its numbers mean little.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

EXPERIMENTS = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(EXPERIMENTS))  # common and gva, as every experiment script
sys.path.insert(1, str(EXPERIMENTS.parent))  # snakejax, when it is not installed
import common  # noqa: E402
from gva import SCRIPT  # noqa: E402
from gva.settings import settings_from_args  # noqa: E402


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/gradient_vs_annealing")
    p.add_argument("--quick", action="store_true", help="the whole pipeline in minutes (smoke test)")
    p.add_argument("--seeds", type=int, default=None, help="test seeds per method (default 10; quick 2)")
    p.add_argument("--tune-seeds", dest="tune_seeds", type=int, default=None)
    p.add_argument("--tune-fraction", dest="tune_fraction", type=float, default=None)
    p.add_argument("--allowance", type=int, default=None, help="hyperparameter configurations per method (default 3)")
    p.add_argument(
        "--budget", type=float, default=None, help="rollouts' worth of simulated steps per run (default 200)"
    )
    p.add_argument("--task", choices=["short", "long"], default="short")
    p.add_argument("--population", type=int, default=None)
    p.add_argument("--chunk", type=int, default=None, help="rollouts per compiled call")
    p.add_argument("--segments", type=int, default=None, help="worm segments (tests use a small worm)")
    p.add_argument("--methods", default=None, help="comma-separated subset of methods")
    p.add_argument("--gradient-factor", dest="gradient_factor", type=float, default=None,
                   help="charge a value-and-gradient at this many forward passes instead of the measured ratio "
                        "(the measurement varies with machine load; fix it to reproduce a run exactly)")
    p.add_argument("--no-diagnostics", dest="diagnostics", action="store_false")
    p.add_argument("--report-only", dest="report_only", action="store_true",
                   help="re-draw the figures, results.md and verdict.md from --out's results.json (no simulation)")
    p.add_argument("--add-transfer", dest="add_transfer", action="store_true",
                   help="with --report-only: (re)score the saved best controllers on the original's objective")
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    out = pathlib.Path(args.out)
    if args.report_only:
        from gva import report

        common.setup_jax()  # off-screen figures
        return report.report_only(out, add_transfer=args.add_transfer)
    settings = settings_from_args(args)
    common.setup_jax(x64=True)  # the slices need float64; the comparison runs in settings.dtype
    from gva import report, runner

    prov = report.provenance()  # the code that runs is the code at the start
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t_start:7.1f} s] {msg}", file=sys.stderr, flush=True)

    log(report.provenance_line(prov))
    body, ledger = runner.run(settings, log, diagnostics=args.diagnostics)
    prov["engine"] = report.ENGINES[ledger.engine]
    seconds = time.perf_counter() - t_start
    cmd = f"python {SCRIPT} " + " ".join(argv if argv is not None else sys.argv[1:])
    summary = dict(command=cmd.strip(), seconds=seconds, provenance=prov, **body)
    report.write_tables(out, summary)
    ledger.save(out / "ledger.npz")  # every evaluation, for re-analysis
    report.write_figures(out, summary)
    report.write_verdict(out, summary)
    log(f"wrote {out}/ in {seconds:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
