"""experiments/ode_reference.py: the worm rebuilt in ODE (optional: needs a C compiler and libode-dev).

Without ODE every test but the one that checks the "unavailable" message is skipped, with the
reason naming what is missing.
"""

from __future__ import annotations

import csv
import json
import math
import pathlib
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
import common  # noqa: E402
import ode_reference as ode  # noqa: E402

REASON = ode.ode_unavailable()
needs_ode = pytest.mark.skipif(REASON is not None, reason=f"ODE unavailable: {REASON}")


def test_unavailable_message_names_the_compiler(monkeypatch):
    monkeypatch.setattr(ode, "_LIB", None)
    monkeypatch.setattr(ode, "COMPILERS", ("no-such-compiler-xyz",))
    monkeypatch.setattr(ode.shutil, "which", lambda name: None)
    msg = ode.ode_unavailable()
    assert msg is not None and "no C compiler" in msg and "\n" not in msg


def test_main_exits_2_with_one_line_when_unavailable(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(ode, "ode_unavailable", lambda: "ODE headers not found (ode/ode.h): install libode-dev")
    assert ode.main(["--quick", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "libode-dev" in err


def _lee2009():
    from snakejax import resolve_controller

    return resolve_controller("lee2009")


@needs_ode
def test_zero_torque_worm_rests():
    """All weights ½ give zero muscle torque: the worm lies still, scores ~0, does not fall."""
    s = _lee2009()
    theta = np.full(s.layout.n_params, 0.5)
    theta[s.layout.n_weights] = 0.7
    objective = common.objective_config()
    for stops in (True, False):
        cfg = ode.worm_config(s.spec, s.layout, objective, 0.01, stops)
        r = ode.ode_rollout(theta, s.spec, s.layout, cfg)
        assert r["completed"] and not r["fell"] and not r["blew_up"]
        assert abs(r["score"]) < 1e-4 and abs(r["distance"]) < 1e-3
        assert r["max_roll"] < 1e-3 and r["anchor_drift"] < 1e-3


@needs_ode
def test_muscle_torques_match_snakejax():
    """The C tent controller equals snakejax's TentController, and the driver applies
    muscle_map @ τ(t) at every step of the first march."""
    import jax.numpy as jnp

    s = _lee2009()
    rng = np.random.default_rng(3)
    lo, hi = s.layout.bounds()
    objective = common.objective_config()
    for theta in (s.params, lo + (hi - lo) * rng.random(s.layout.n_params)):
        t = np.linspace(-0.3, 7.1, 997)
        ours = ode.muscle_torques(theta, s.layout, t)
        ctrl = s.layout.unflatten(jnp.asarray(np.repeat(theta[None], t.size, 0), jnp.float64))
        ref = np.asarray(ctrl.muscle_torques(jnp.asarray(t, jnp.float64))).T
        np.testing.assert_allclose(ours, ref, atol=1e-4)
        dt = 0.01
        n = int(round(objective.gait.march_time / dt))
        cfg = ode.worm_config(s.spec, s.layout, objective, dt, True)
        r = ode.ode_rollout(theta, s.spec, s.layout, cfg, log_steps=n)
        steps = np.arange(n) * dt
        want = ode.muscle_torques(theta, s.layout, steps) @ s.spec.muscle_matrix().T
        np.testing.assert_allclose(r["tau"], want, atol=1e-9)


@needs_ode
def test_bad_input_one_line_errors(tmp_path):
    with pytest.raises(SystemExit, match="unknown controller"):
        ode.main(["--controllers", "nope", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="not found"):
        ode.main(["--controllers", "docs/controllers/missing.json", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="--dts must be positive"):
        ode.main(["--dts", "0.01,0", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="--nudges must be >= 0"):
        ode.main(["--nudges", "-1", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="go together"):
        ode.main(["--contact-erp", "0.2", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="--contact-erp must be in"):
        ode.main(["--contact-erp", "1.5", "--contact-cfm", "1e-5", "--out", str(tmp_path)])
    s = _lee2009()
    with pytest.raises(ValueError, match="dt must be positive"):
        ode.worm_config(s.spec, s.layout, common.objective_config(), -0.01, True)


def test_nudges_are_the_cli_copies():
    """Same formula and seeding as ``snakejax evaluate --nudges``."""
    s = _lee2009()
    lo, hi = s.layout.bounds()
    want = np.clip(s.params + 1e-6 * (hi - lo) * np.random.default_rng(0).standard_normal((5, s.params.size)), lo, hi)
    np.testing.assert_array_equal(ode.nudge_copies(s.params, s.layout, 5, 1e-6, 0), want)


def _read(path):
    with open(path, newline="") as fh:
        r = csv.DictReader(fh)
        return r.fieldnames, list(r)


def _check_quick_outputs(tmp_path, snakejax: bool):
    cols, rows = _read(tmp_path / "ode_reference.csv")
    assert cols == list(ode.ROWS)
    n_ctrl = len(ode.default_controllers())
    assert len(rows) == n_ctrl * 2 * 2 * 2  # controllers x dts x stops x copies
    for r in rows:
        for k in ("dt", "score", "speed", "distance", "time", "max_roll_deg", "anchor_drift") + (
                ("snakejax_score",) if snakejax else ()):
            assert math.isfinite(float(r[k])), (k, r)
        assert r["stops"] in ("0", "1") and r["fell"] in ("0", "1")
    cols, summary = _read(tmp_path / "ode_summary.csv")
    assert cols == list(ode.SUMMARY)
    assert len(summary) == n_ctrl * 2 * 2
    for r in summary:
        for k in ("ode_mean", "ode_std", "anchor_drift_max") + (("snakejax_mean", "snakejax_std") if snakejax else ()):
            assert math.isfinite(float(r[k])), (k, r)
    info = json.loads((tmp_path / "summary.json").read_text())
    assert info["mode"] == "quick" and len(info["summary"]) == len(summary) and info["wall_time"] > 0
    assert info["snakejax"] is snakejax and info["commit"]
    assert (tmp_path / "ode_reference.png").stat().st_size > 1000


@needs_ode
def test_quick_run_ode_side(tmp_path):
    """``--quick --no-snakejax``: every output, the ODE columns finite (a few seconds)."""
    assert ode.main(["--quick", "--no-snakejax", "--out", str(tmp_path)]) == 0
    _check_quick_outputs(tmp_path, snakejax=False)


@needs_ode
@pytest.mark.slow
def test_quick_run_writes_every_output(tmp_path):
    """``--quick`` with the snakejax side (compiles snakejax's evaluator: ~40 s)."""
    assert ode.main(["--quick", "--out", str(tmp_path)]) == 0
    _check_quick_outputs(tmp_path, snakejax=True)


@needs_ode
@pytest.mark.slow
def test_first_steps_follow_snakejax():
    """Sign and scale check: over the first 0.2 s of lee2009's march the ODE joint angles
    follow snakejax's (same torques; the contact models differ, so only roughly)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import snakejax as sj
    from snakejax.task.objective import rollout

    s = _lee2009()
    objective = common.objective_config()
    dt, n = 0.002, 100
    r = ode.ode_rollout(s.params, s.spec, s.layout, ode.worm_config(s.spec, s.layout, objective, dt, True), log_steps=n + 1)
    _, rec = rollout(sj.make_system(s.spec, dtype="float64"), s.params, dt, n, config=objective, record_every=1)
    q_sj, q_ode = np.asarray(rec.q)[-1], r["q"][n]
    assert np.max(np.abs(q_ode - q_sj)) < 0.1 and np.max(np.abs(q_sj)) > 0.3
    assert np.all(np.sign(q_ode[np.abs(q_sj) > 0.05]) == np.sign(q_sj[np.abs(q_sj) > 0.05]))


def test_default_controllers_leave_out_the_gaits_ode_cannot_rebuild():
    """Steered pitch-yaw and travelling-wave gaits have no ODE counterpart: the default list skips
    them, and naming one is a one-line error."""
    import ode_reference

    names = ode_reference.default_controllers()
    assert names[0] == "lee2009" and "docs/controllers/solid_default_seed0.json" in names
    assert not any("wave" in n or "steer" in n for n in names)
    import snakejax as sj

    saved = sj.load_controller(ROOT / "docs/controllers/slope02_wave_seed1.json")
    with pytest.raises(ValueError, match="tent profile per muscle"):
        ode_reference.check_spec(saved.spec, saved.layout)
