"""``snakejax evaluate`` on the lee2009 preset and on controller files."""

import json
import pathlib

import numpy as np
import pytest

from snakejax.cli import main
from snakejax.control.controller import lee2009
from snakejax.control.files import save_controller

CONTROLLERS = pathlib.Path(__file__).resolve().parents[1] / "docs" / "controllers"

KEYS = {"speed", "body_lengths_per_s", "distance", "time", "fell", "blew_up", "score", "completed", "controller"}


def _json(capsys, argv):
    rc = main(argv)
    out = capsys.readouterr().out
    return rc, json.loads(out)  # the whole of stdout is exactly one JSON object


def test_evaluate_preset_json_text_and_file(capsys, tmp_path):
    rc, res = _json(capsys, ["evaluate", "--controller", "lee2009", "--json"])
    assert rc == 0 and KEYS <= set(res)
    assert res["controller"] == "lee2009" and res["slope"] == 0.0 and res["friction"] == 1.0 and res["dt"] == 5e-4
    assert res["blew_up"] is False and res["completed"] is True and isinstance(res["fell"], bool)
    assert isinstance(res["speed"], float) and res["body_lengths_per_s"] == pytest.approx(res["speed"] / 10)
    assert res["speed"] == pytest.approx(res["distance"] / res["time"])
    assert 10.0 < res["time"] <= 15.02  # three march (3 s) / pause (<= 2 s) cycles

    # The same controller from a file gives the same numbers; text output names the score.
    path = tmp_path / "lee.json"
    save_controller(path, lee2009(), name="lee2009")
    rc, from_file = _json(capsys, ["evaluate", "--controller", str(path), "--json"])
    assert rc == 0 and {k: from_file[k] for k in KEYS} == {k: res[k] for k in KEYS}
    assert main(["evaluate", "lee2009"]) == 0  # the controller positionally, as in `snakejax animate`
    text = capsys.readouterr().out
    assert "score" in text and "body lengths / s" in text and f"{res['speed']:.6g}" in text

    # Nudged copies: the chaos spread is reported beside the nominal score (same compiled chunk).
    rc, nud = _json(capsys, ["evaluate", "--controller", "lee2009", "--nudges", "3", "--json"])
    nd = nud["nudged"]
    assert rc == 0 and nud["score"] == res["score"] and nd["count"] == 3 and nd["scale"] == 1e-6
    assert nd["blew_up"] == 0 and nd["min"] <= nd["median"] <= nd["max"] and nd["std"] >= 0

    # Twice the contact stiffness is another model: reported, and scored through ContactParams.
    rc, stiff = _json(capsys, ["evaluate", "lee2009", "--stiffness", "10000", "--json"])
    import snakejax as sj

    direct = sj.evaluate(lee2009(), contact=sj.ContactParams(stiffness=1e4))
    assert rc == 0 and stiff["stiffness"] == 1e4 and res["stiffness"] == 5e3
    assert stiff["score"] == float(np.asarray(direct.score)) != res["score"]


def test_a_file_scored_under_other_physics_says_so_in_one_line(capsys, tmp_path):
    """A file that records its physics and task, scored at another dt and on another body
    (``--body``), gets exactly one ``note:`` line on stderr naming both; scored as made, none."""
    import snakejax as sj
    from snakejax.control.files import physics_record, task_record

    spec = sj.WormSpec.solid()
    path = tmp_path / "made.json"
    save_controller(path, lee2009(), spec=spec, name="made", physics=physics_record(spec, sj.ContactParams(), 1e-3),
                    task=task_record("flat", 0.0, 0.0, 3.0, 2.0, 3))
    rc, res = _json(capsys, ["evaluate", "lee2009", "--json"])
    assert rc == 0 and "note:" not in capsys.readouterr().err  # a preset records nothing to compare
    assert main(["evaluate", str(path), "--body", "permeable", "--json"]) == 0
    captured = capsys.readouterr()
    notes = [line for line in captured.err.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "dt 0.001 -> 0.0005" in notes[0] and "body solid -> permeable" in notes[0]
    res = json.loads(captured.out)
    assert res["physics"]["body"] == "permeable" and "dt 0.001 -> 0.0005" in res["differs_from_file"]
    assert res["score"] == pytest.approx(float(np.asarray(sj.evaluate(lee2009()).score)))  # the preset's body


def test_devices_flag_errors_are_named(capsys):
    assert main(["--devices", "0", "evaluate", "--controller", "lee2009"]) == 2
    assert "--devices must be >= 1" in capsys.readouterr().err


def test_evaluate_bad_input(capsys, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    for argv, word in [
        (["--controller", str(bad)], "not valid JSON"),
        (["--controller", str(tmp_path / "none.json")], "not found"),
        (["--controller", "lee2010"], "unknown controller"),
        (["--controller", "lee2009", "--dt", "0"], "--dt"),
        (["--controller", "lee2009", "--friction", "-1"], "--friction"),
        (["--controller", "lee2009", "--nudges", "-2"], "--nudges"),
        (["--controller", "lee2009", "--nudges", "2", "--nudge-scale", "nan"], "--nudge-scale"),
        (["--controller", "lee2009", "--stiffness", "0"], "--stiffness must be positive"),
    ]:
        assert main(["evaluate", *argv, "--json"]) == 2
        captured = capsys.readouterr()
        assert word in captured.err and captured.out == ""


def test_evaluate_on_bump_fields_reports_heading_and_drift(capsys):
    # The original's gait on one short cycle (the report, not the gait, is under test), with the
    # relief probes switched off by the flag.
    argv = ["evaluate", "--controller", "lee2009", "--terrain", "bumps", "--march-time", "0.8", "--max-pause", "0.4",
            "--cycles", "1", "--bump-height", "0.05", "--terrains", "2", "--terrain-seed", "7", "--relief-contact", "off",
            "--json"]
    rc, res = _json(capsys, argv)
    assert rc == 0 and KEYS <= set(res) and res["physics"]["relief_contact"] is False
    assert {"heading_error_deg", "lateral_drift", "pause_bend_deg"} <= set(res)
    tr = res["terrains"]
    assert tr["count"] == 2 and tr["first_seed"] == 7 and 0.0 <= tr["within_10deg"] <= 1.0
    assert res["score"] == pytest.approx(tr["score_mean"]) and "bumps H 0.05" in res["terrain"]
    for bad, msg in ((["--bump-height", "-0.1"], "bump height must be >= 0"),
                     (["--terrains", "3"], "needs --terrain bumps"),
                     (["--terrain", "flat", "--slope", "0.1"], "use terrain 'slope'")):
        base = ["evaluate", "--controller", "lee2009"] + (["--terrain", "bumps"] if bad[0] == "--bump-height" else [])
        assert main(base + bad) == 2
        assert msg in capsys.readouterr().err
