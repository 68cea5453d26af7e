"""experiments/gradient_vs_annealing.py: the quick mode runs the whole pipeline and writes every
output.  The default test runs a smaller smoke variant (a 3-segment worm, four methods, no
tuning); the
slow one runs ``--quick`` as documented (the full worm, every method)."""

from __future__ import annotations

import csv
import json
import math
import os
import pathlib
import subprocess
import sys
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "gradient_vs_annealing.py"
PNG = b"\x89PNG\r\n\x1a\n"
FIGURES = [
    "learning_curves_steps.png",
    "learning_curves_wall.png",
    "gradient_variance_horizon.png",
    "chaos_slices.png",
    "estimator_cosine.png",
]


def _run(out, *args, timeout=900):
    env = dict(os.environ)
    env["MPLBACKEND"] = "Agg"
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--out", str(out), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    print(f"gradient_vs_annealing --quick {' '.join(args)}: {time.perf_counter() - t0:.1f} s")
    return proc


def _check_outputs(out, n_methods):
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == PNG and len(data) > 5000, name
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == n_methods
    res = json.loads((out / "results.json").read_text())
    assert not res["errors"]
    assert res["gradient_factor"] > 1.0
    for r in rows:
        for k in ("median", "iqm", "iqm_ci_low", "iqm_ci_high", "budget_steps"):
            assert math.isfinite(float(r[k])), (r["method"], k)
        assert float(r["iqm_ci_low"]) <= float(r["iqm"]) + 1e-9 <= float(r["iqm_ci_high"]) + 2e-9
        # Nothing is counted beyond the budget; the ledger and the wrapper agree where the
        # library's own counters are exact (no line searches under vmap).
        assert float(r["steps_used_median"]) <= float(r["budget_steps"]) * (1 + 1e-9)
        if r["method"] in ("anneal-restart", "optimistix-bfgs", "optax-adam-zeroth-order"):
            assert float(r["steps_charged_median"]) == pytest.approx(float(r["wrapper_steps_median"]), rel=1e-6), r
    for m in rows:
        c = res["curves"][m["method"]]
        assert len(c["steps"]) == res["settings"]["seeds"] and len(c["steps_grid"]) == 41
    assert {c["stage"] for c in res["horizon"]["cases"]} == {"start", "mid", "final"}
    assert all(math.isfinite(c["ftle_median"]) for c in res["horizon"]["cases"])
    assert len(res["slices"]) == 2 and len(res["estimator_cosine"]) > 0
    verdict = (out / "verdict.md").read_text()
    assert "Ranking" in verdict and "chaos" in verdict
    return rows, res


def test_smoke_small_worm_writes_every_output(tmp_path):
    methods = "anneal-restart,optimistix-bfgs,jaxopt-lbfgsb,hybrid-anneal-bfgs"
    _run(tmp_path, "--segments", "3", "--allowance", "1", "--methods", methods)
    rows, res = _check_outputs(tmp_path, 4)
    assert [r["method"] for r in rows] == methods.split(",")
    assert res["settings"]["segments"] == 3


@pytest.mark.slow
def test_quick_mode_writes_every_output(tmp_path):
    _run(tmp_path)
    from snakejax.search.optimize import evosax_available

    rows, _ = _check_outputs(tmp_path, 19 if evosax_available() else 17)
    families = {r["family"] for r in rows}
    assert families == {"zeroth-order", "gradient", "smoothed gradient", "hybrid"}
