"""Smoke test of experiments/contact_study.py: the quick mode writes the CSV and figures."""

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
SCRIPT = ROOT / "experiments" / "contact_study.py"

EXPECTED_COLUMNS = [
    "study",
    "friction_model",
    "stiffness",
    "damping_ratio",
    "damping",
    "dt",
    "duration",
    "slope",
    "friction",
    "velocity_eps",
    "blew_up",
    "blowup_time",
    "max_penetration_pct",
    "final_penetration_pct",
    "horizontal_drift",
    "final_kinetic_energy",
    "horizon",
    "distance",
    "ref_distance",
    "rel_error",
    "chaos_floor",
    "traj_error",
    "creep_speed",
    "creep_predicted",
]
FIGURES = ["rest_penetration.png", "dt_convergence.png", "incline_creep.png"]


def _num(x: str) -> float:
    return float(x) if x != "" else math.nan


@pytest.mark.slow  # ~1.5 min
def test_quick_contact_study_writes_csv_and_figures(tmp_path):
    out = tmp_path / "study"
    env = dict(os.environ)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=3600,  # a hang guard only
        env=env,
    )
    elapsed = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    print(f"quick contact study: {elapsed:.1f} s")
    assert "recommended:" in proc.stdout

    for name in FIGURES:
        png = out / name
        assert png.is_file() and png.stat().st_size > 1000, name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name

    with open(out / "contact_study.csv", newline="") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == EXPECTED_COLUMNS
        rows = list(reader)
    assert {r["study"] for r in rows} == {"rest", "wave", "wave_ref", "wave_ref_perturbed", "incline"}
    assert {r["friction_model"] for r in rows} == {"anchor", "velocity"}
    for r in rows:
        assert r["blew_up"] in ("0", "1")
        assert _num(r["stiffness"]) > 0 and _num(r["dt"]) > 0
        assert math.isclose(
            _num(r["damping"]), _num(r["damping_ratio"]) * math.sqrt(_num(r["stiffness"])), rel_tol=1e-4
        )

    # A few physical sanity checks on the quick grid (deterministic, with wide margins).
    rest_1ms = [r for r in rows if r["study"] == "rest" and _num(r["dt"]) == 1e-3]
    assert rest_1ms and all(r["blew_up"] == "0" and _num(r["max_penetration_pct"]) < 1.0 for r in rest_1ms)
    anchor = [r for r in rows if r["study"] == "incline" and r["friction_model"] == "anchor" and _num(r["dt"]) == 1e-3]
    assert anchor and all(abs(_num(r["creep_speed"])) < 1e-3 for r in anchor)  # static friction holds
    vel = [
        r
        for r in rows
        if r["study"] == "incline" and r["friction_model"] == "velocity" and _num(r["velocity_eps"]) == 0.1
    ]
    assert vel and all(math.isclose(_num(r["creep_speed"]), _num(r["creep_predicted"]), rel_tol=0.1) for r in vel)
    refs = [r for r in rows if r["study"] == "wave_ref"]
    assert refs and all(_num(r["rel_error"]) == 0.0 for r in refs)

    rec = json.loads((out / "recommendation.json").read_text())
    assert rec["mode"] == "quick"
    assert {"stiffness", "damping", "dt"} <= set(rec)
