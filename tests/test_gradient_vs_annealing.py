"""experiments/gradient_vs_annealing.py (the entry of experiments/gva/): the quick mode runs the
whole pipeline and writes every output, each table with its provenance.  The default tests
check the method table and run a smaller smoke variant (a 3-segment worm, four methods, no
tuning); the slow one runs ``--quick`` as documented (the full worm, every method)."""

from __future__ import annotations

import csv
import json
import math
import os
import pathlib
import re
import subprocess
import sys
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "gradient_vs_annealing.py"
sys.path.insert(0, str(ROOT / "experiments"))  # gva, as the script imports it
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
    prov = res["provenance"]  # every table says where it came from
    assert re.fullmatch(r"[0-9a-f]{40}|unknown", prov["commit"]) and prov["dirty"] in (True, False, None)
    assert "one engine" in prov["engine"]
    assert all(r["commit"] == prov["commit"] and r["engine"] == prov["engine"] for r in rows)
    md = (out / "results.md").read_text()
    assert prov["commit"] in md and "one engine" in md and md.count("\n| ") == n_methods + 1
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


def test_method_table_runs_the_library_methods():
    from gva.methods import FAMILIES, build_methods, table
    from gva.settings import Settings

    from snakejax.search.optimize import METHODS

    rows = table(evosax=True)
    assert len({m.name for m in rows}) == len(rows) == 19
    for m in rows:
        assert m.library in METHODS and m.family in FAMILIES, m.name
        assert len(m.grid) == 3 and len({json.dumps(c, sort_keys=True) for c in m.grid}) == 3, m.name
    picked = build_methods(Settings(methods=("optimistix-bfgs", "anneal-restart"), allowance=2))
    assert [m.name for m in picked] == ["anneal-restart", "optimistix-bfgs"] and all(len(m.grid) == 2 for m in picked)
    with pytest.raises(SystemExit, match="unknown --methods"):
        build_methods(Settings(methods=("no-such-method",)))


@pytest.mark.slow  # ~2 min; the optimizers and the ledger are tested in test_optimize / test_kernel
def test_smoke_small_worm_writes_every_output(tmp_path):
    methods = "anneal-restart,optimistix-bfgs,jaxopt-lbfgsb,hybrid-anneal-bfgs"
    _run(tmp_path, "--segments", "3", "--allowance", "1", "--methods", methods)
    rows, res = _check_outputs(tmp_path, 4)
    assert [r["method"] for r in rows] == methods.split(",")
    assert res["settings"]["segments"] == 3


@pytest.mark.slow
def test_quick_mode_writes_every_output(tmp_path):
    # The full worm's compiles dominate (ledger programs, their batch-1 variants for the single
    # tuning seed, diagnostics): ≈ 14 min alone on 2 cores, 21 min with other jobs on them.
    _run(tmp_path, timeout=2400)
    from snakejax.search.optimize import evosax_available

    rows, _ = _check_outputs(tmp_path, 19 if evosax_available() else 17)
    families = {r["family"] for r in rows}
    assert families == {"zeroth-order", "gradient", "smoothed gradient", "hybrid"}
