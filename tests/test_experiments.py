"""Smoke tests of the experiment scripts: each ``--quick`` run writes its tables and figures.

Each script runs as a subprocess (as a user would run it) into a temporary folder, with the
persistent compilation cache of ``conftest.py`` so repeated runs skip most compiling.
"""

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
PNG = b"\x89PNG\r\n\x1a\n"


def _run(script: str, *args, timeout=1800) -> str:  # a hang guard, far beyond a 5x slower machine
    env = dict(os.environ)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / script), "--quick", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    print(f"{script} --quick: {time.perf_counter() - t0:.1f} s")
    return proc.stdout


def _rows(path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _png(path):
    assert path.is_file() and path.stat().st_size > 1000, path
    assert path.read_bytes()[:8] == PNG, path


def _num(x) -> float:
    return float(x) if x != "" else math.nan


def test_slopes_quick_trains_robust_controller_and_writes_table(tmp_path):
    out = tmp_path / "slopes"
    stdout = _run("slopes.py", "--out", str(out), "--train-robust", "--controller", "lee2009")
    assert "speed along the slope" in stdout
    best = out / "robust" / "best_controller.json"
    assert best.is_file() and json.loads(best.read_text())["format"] == "snakejax.controller"
    cfg = json.loads((out / "robust" / "config.json").read_text())
    assert cfg["slope"] == 0.0 and cfg["extra_slopes"] == [0.1, 0.2]
    _png(out / "advance_vs_slope.png")
    rows = _rows(out / "slopes.csv")
    assert {r["controller"] for r in rows} == {"lee2009", "slope"}
    assert sorted({float(r["slope"]) for r in rows}) == [-0.1, 0.1, 0.3]
    assert len(rows) == 2 * 3 * 2  # controllers x slopes x members
    for r in rows:
        assert r["fell"] in ("0", "1") and r["valid"] == "1"
        assert math.isfinite(_num(r["speed"])) and _num(r["score"]) == (0.0 if r["fell"] == "1" else _num(r["speed"]))
    summ = _rows(out / "slopes_summary.csv")
    assert len(summ) == 6
    for s in summ:
        assert _num(s["speed_min"]) <= _num(s["speed_mean"]) <= _num(s["speed_max"])
    info = json.loads((out / "summary.json").read_text())
    assert info["mode"] == "quick" and info["robust_run"].endswith("robust")


@pytest.mark.slow  # ~1 min
def test_sensitivity_quick_writes_tables_and_flags(tmp_path):
    out = tmp_path / "sens"
    stdout = _run("sensitivity.py", "--out", str(out), "--controller", "lee2009")
    assert "exploit" in stdout
    for name in ("sensitivity_scores.png", "divergence.png", "dt_convergence.png"):
        _png(out / name)
    rows = _rows(out / "sensitivity.csv")
    fams = {r["family"] for r in rows}
    assert fams == {"nominal", "lane", "dt", "stiffness", "nudge", "dtype"}
    lanes = [r for r in rows if r["family"] == "lane"]
    assert sorted(int(r["sample"]) for r in lanes) == list(range(1, 16))  # the nominal is lane 0
    assert {r["dtype"] for r in rows} == {"float32", "float64"}
    nominal = next(r for r in rows if r["family"] == "nominal")
    assert all(0 <= _num(r["predictable_s"]) <= 0.8 + 1e-9 for r in rows)
    div = _rows(out / "divergence.csv")
    assert {r["reference"] for r in div} == {"nominal", "finest_dt"}
    nom_div = [r for r in div if r["family"] == "nominal" and r["reference"] == "nominal"]
    assert nom_div and all(_num(r["abs_diff"]) == 0.0 for r in nom_div)
    summ = _rows(out / "sensitivity_summary.csv")
    assert len(summ) == 1 and summ[0]["gait"] == "lee2009" and summ[0]["exploit"] in ("0", "1")
    assert int(summ[0]["lane_distinct"]) == 1  # the engine is elementwise: every lane gives the same bits
    assert _num(summ[0]["lane_min"]) <= _num(summ[0]["nominal_score"]) <= _num(summ[0]["lane_max"])
    assert math.isclose(_num(summ[0]["nominal_score"]), _num(nominal["score"]))


@pytest.mark.slow  # ~2 min; resume is covered by test_train by default
def test_sweep_quick_resumes_without_redoing_points(tmp_path):
    out = tmp_path / "sweep"
    _run("sweep.py", "--out", str(out))
    _png(out / "sweep_heatmap.png")
    rows = _rows(out / "sweep.csv")
    assert len(rows) == 8 and len({r["point_id"] for r in rows}) == 8  # 2 cooling x 2 scale x 2 N tents
    assert {r["group"] for r in rows} == {"pop4_N5_march0.5_pause0.3", "pop4_N9_march0.5_pause0.3"}
    for r in rows:
        assert int(r["evaluations"]) == 8 and int(r["iterations"]) == 2
        assert 0 <= _num(r["reeval_valid"]) <= 1 and math.isfinite(_num(r["reeval_mean"]))
    curves = _rows(out / "sweep_curves.csv")
    assert len(curves) == 8 * 2
    best = json.loads((out / "best.json").read_text())
    assert best["best"]["point_id"] in {r["point_id"] for r in rows}

    # A finished sweep restarts without running anything.
    stdout = _run("sweep.py", "--out", str(out))
    assert "8 already in" in stdout and "0 to run" in stdout
    assert _rows(out / "sweep.csv") == rows

    # Interrupted: drop one group's rows (and a torn last line); only those points run again.
    keep = [r for r in rows if r["group"].startswith("pop4_N9")]
    with open(out / "sweep.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(keep)
        fh.write(keep[0]["point_id"] + ",4,0.5")  # a row cut short by a kill
    stdout = _run("sweep.py", "--out", str(out))
    assert "4 already in" in stdout and "4 to run" in stdout
    again = [r for r in _rows(out / "sweep.csv") if None not in r.values()]
    assert {r["point_id"] for r in again} == {r["point_id"] for r in rows}
    by_id = {r["point_id"]: r for r in rows}
    for r in again:  # the recomputed points reproduce the first run exactly
        assert r["best_score"] == by_id[r["point_id"]]["best_score"]

    # Other budget settings in the same folder are refused.
    env = dict(os.environ)
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "sweep.py"), "--quick", "--evals", "12", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
        timeout=1800,  # a hang guard only
    )
    assert proc.returncode != 0 and "other settings" in proc.stderr


@pytest.mark.slow  # ~1.5 min: two tiny trainings; the pieces are tested in test_terrain / test_steering
def test_terrain_quick_trains_both_pitch_yaw_gaits_and_writes_the_study(tmp_path):
    _run("terrain.py", "--out", str(tmp_path), timeout=3600)
    rows = _rows(tmp_path / "terrain.csv")
    gaits = {r["gait"] for r in rows}
    assert {"pitch (solid_default_seed0)", "pitch-yaw open", "pitch-yaw steered"} <= gaits
    assert {float(r["height"]) for r in rows} == {0.0, 0.05}
    assert len(rows) == len(gaits) * 2 * 4  # gaits x heights x unseen fields
    summary = _rows(tmp_path / "terrain_summary.csv")
    for r in summary:
        assert 0.0 <= _num(r["within_10deg"]) <= 1.0 and 0.0 <= _num(r["pause_straight"]) <= 1.0
    # The pitch-only worm cannot turn: on flat ground its heading stays put on every field.
    flat = [r for r in summary if r["gait"].startswith("pitch (") and float(r["height"]) == 0.0]
    assert flat and _num(flat[0]["within_10deg"]) == 1.0
    steer = json.loads((tmp_path / "runs" / "steered" / "best_controller.json").read_text())
    assert steer["steer_muscles"] == [3, 4] and steer["spec"]["joints"] == "pitch-yaw"
    _png(tmp_path / "terrain.png")
    assert json.loads((tmp_path / "summary.json").read_text())["fields"] == 4


@pytest.mark.slow  # ~1.5 min on 2 cores, most of it the one kernel compile
def test_dt_study_quick_writes_the_comparison(tmp_path):
    stdout = _run("dt_study.py", "--out", str(tmp_path))
    assert "max/path" in stdout
    rows = _rows(tmp_path / "dt_study.csv")
    # 2 gaits x 2 coarser steps x 2 horizons, each against the finest step (0.5 ms in quick mode).
    assert len(rows) == 2 * 2 * 2
    assert {r["gait"] for r in rows} == {"lee2009", "travelling-wave"}
    assert {float(r["dt"]) for r in rows} == {0.002, 0.001} and {r["reference_dt"] for r in rows} == {"0.0005"}
    for r in rows:
        assert r["comparison"] == "dt_vs_finest" and r["dtype"] == "float32"
        mx, rms, trav = _num(r["max_err"]), _num(r["rms_err"]), _num(r["travelled"])
        assert 0 <= rms <= mx and trav > 0
        assert math.isclose(_num(r["rel_max"]), mx / trav) and r["within_5pct"] == str(int(mx / trav <= 0.05))
    scores = _rows(tmp_path / "dt_scores.csv")
    assert len(scores) == 2 * 3 and all(r["completed"] == "1" and r["blew_up"] == "0" for r in scores)
    for name in ("dt_study.png", "dt_paths.png"):
        _png(tmp_path / name)
    info = json.loads((tmp_path / "summary.json").read_text())
    assert info["mode"] == "quick" and info["reference_dt"] == 0.0005 and info["tolerance"] == 0.05


def test_expected_speed_budgets_are_spaced_by_root_ten_and_end_at_the_budget():
    sys.path.insert(0, str(ROOT / "experiments"))
    import expected_speed

    assert expected_speed.budgets(20000) == [1000, 3162, 10000, 20000]
    assert expected_speed.budgets(1000) == [1000] and expected_speed.budgets(500) == [500]
    with pytest.raises(SystemExit, match="--budget"):
        expected_speed.budgets(0)
    with pytest.raises(SystemExit, match="unknown 'annealing'"):
        expected_speed.main(["--strategies", "annealing", "--out", "/nonexistent/x"])


@pytest.mark.slow  # ~1.5 min: 16 tiny searches
def test_expected_speed_quick_writes_curves_and_resumes(tmp_path):
    _run("expected_speed.py", "--out", str(tmp_path))
    rows = _rows(tmp_path / "expected_speed.csv")
    # 2 cases x 2 strategies x 2 families x 2 seeds, each re-scored at budgets 100, 316, 400
    assert len(rows) == 2 * 2 * 2 * 2 * 3
    for r in rows:
        assert int(r["rollouts"]) >= int(r["budget"]) and int(r["valid_copies"]) <= 3
        assert math.isfinite(_num(r["expected"])) and _num(r["expected_se"]) >= 0
    summary = _rows(tmp_path / "expected_speed_summary.csv")
    assert len(summary) == 2 * 2 * 2 * 3 and all(r["runs"] == "2" for r in summary)
    _png(tmp_path / "expected_speed.png")
    before = (tmp_path / "expected_speed.csv").read_text()
    out = _run("expected_speed.py", "--out", str(tmp_path))  # every run is done: nothing is redone
    assert "seed" not in out and (tmp_path / "expected_speed.csv").read_text() == before


def test_the_default_dt_is_the_one_the_dt_study_supports():
    """``DEFAULT_DT`` is a step at which the shipped dt study (``docs/data/dt_study/``, a full
    run) finds every gait's 1-s centre-of-mass path within 5 % of both finer references, in
    both precisions, for at least three gaits of different kinds — and a coarser step fails."""
    import snakejax as sj

    info = json.loads((ROOT / "docs" / "data" / "dt_study" / "summary.json").read_text())
    assert info["mode"] == "full" and info["default_dt"] == sj.DEFAULT_DT and len(info["gaits"]) >= 3
    assert {"lee2009", "travelling-wave"} <= set(info["gaits"])  # the preset, a hand-made wave, trained gaits
    ms = f"{sj.DEFAULT_DT * 1e3:g}ms"
    for comparison in ("dt_vs_quarter_ms", "dt_vs_finest"):
        for dtype in info["dtypes"]:
            passing = info["within_5pct"][f"{comparison} {dtype} dt={ms} horizon=1s"]
            assert sorted(passing) == sorted(info["gaits"]), (comparison, dtype, passing)
    coarser = [dt for dt in info["dts"] if dt > sj.DEFAULT_DT]
    assert coarser and all(
        len(info["within_5pct"][f"dt_vs_quarter_ms float32 dt={dt * 1e3:g}ms horizon=1s"]) < len(info["gaits"])
        for dt in coarser)


def test_kernel_ab_refuses_a_folder_without_snakejax(tmp_path):
    res = subprocess.run([sys.executable, str(ROOT / "experiments" / "kernel_ab.py"), "--old", str(tmp_path)],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "--old must name a checkout holding snakejax/" in res.stderr


def test_mujoco_reference_quick_scores_in_both_witnesses_and_resumes(tmp_path):
    """One shipped gait, 2 copies, the quick objective: snakejax, MuJoCo (default and stiff
    contact) and ODE rows land in scores.csv and the summary; a second run redoes nothing."""
    _run("mujoco_reference.py", "--controllers", "wave=docs/controllers/slope02_wave_seed1.json", "--out", str(tmp_path))
    rows = _rows(tmp_path / "scores.csv")
    engines = {r["engine"] for r in rows}
    assert {"snakejax", "mujoco_default", "mujoco_stiff"} <= engines
    assert all(r["completed"] == "1" and r["blew_up"] == "0" for r in rows)
    info = json.loads((tmp_path / "summary.json").read_text())
    wave = info["controllers"]["wave"]
    assert wave["snakejax"]["copies"] == 2 and wave["mujoco_stiff"]["ratio_to_snakejax"] is not None
    assert info["mujoco"]["self_collision"] is True and info["mujoco"]["joint_ranges"] is True
    stamp = (tmp_path / "scores.csv").stat().st_mtime_ns
    out = _run("mujoco_reference.py", "--controllers", "wave=docs/controllers/slope02_wave_seed1.json",
               "--out", str(tmp_path))
    assert (tmp_path / "scores.csv").stat().st_mtime_ns == stamp and "mujoco_default:" not in out


def _small_gait(tmp_path, n_segments: int = 5) -> str:
    """A strong tent program on a small worm, written as a controller file: the smoke tests of the
    cost benchmarks build its small kernels instead of the 10-segment worm's."""
    import numpy as np

    import snakejax as sj

    spec = sj.WormSpec(n_segments=n_segments, n_muscles=1, muscle_map=((1.0,),) * (n_segments - 1))
    layout = sj.ControllerLayout(n_muscles=1)
    theta = np.asarray([1.0, 0.0] * (layout.n_nodes // 2) + [1.0] * (layout.n_nodes % 2) + [0.6])
    path = tmp_path / "small_gait.json"
    sj.save_controller(path, theta, layout=layout, spec=spec, name="small_gait")
    return str(path)


def test_collision_cost_quick_reports_both_bodies_in_both_engines(tmp_path):
    _run("collision_cost.py", "--gait", _small_gait(tmp_path), "--out", str(tmp_path))
    doc = json.loads((tmp_path / "collision_cost.json").read_text())
    rows = doc["results"]
    assert {(r["engine"], r["body"]) for r in rows} == {(e, b) for e in ("kernel", "mujoco") for b in ("solid", "permeable")}
    assert all(r["candidate_steps_per_s"] > 0 for r in rows)
    s = doc["summary"]["folding"]
    assert 0 < s["kernel_solid_vs_permeable_wall"] < 2 and s["kernel_vs_mujoco_solid_wall"] > 0
    assert doc["machine"]["cpu_model"] and doc["machine"]["vector_isa"]


def test_relief_cost_quick_times_both_contact_models(tmp_path):
    _run("relief_cost.py", "--gait", _small_gait(tmp_path), "--out", str(tmp_path))
    doc = json.loads((tmp_path / "relief_cost.json").read_text())
    rows = doc["results"]
    assert {(r["workload"], r["contact"]) for r in rows} == {("gait", "corners"), ("gait", "relief")}
    assert all(r["candidate_steps_per_s"] > 0 and r["library_bytes"] > 0 for r in rows)
    assert 0 < doc["summary"]["gait"]["relief_vs_corners_wall_2thr"] < 2
    assert doc["machine"]["cpu_model"] and doc["machine"]["vector_isa"]


def test_contact_probe_quick_scores_one_gait_in_both_engines(tmp_path):
    # The gait of the MuJoCo reference's quick test: one kernel for both.
    _run("contact_probe.py", "--controller", "docs/controllers/slope02_wave_seed1.json", "--out", str(tmp_path))
    doc = json.loads((tmp_path / "contact_probe.json").read_text())
    rows = doc["rows"]
    assert [(r["engine"], r["setting"]) for r in rows] == [
        ("snakejax", "nominal"), ("snakejax", "ground stiffness x0.2"), ("mujoco", "default"), ("mujoco", "stiff (5 ms)")]
    assert all(r["copies"] == 1 and r["blew_up"] == 0 and r["mean"] is not None for r in rows)
    assert rows[0]["ratio_to_snakejax"] == 1.0 and doc["machine"]["vector_isa"]
