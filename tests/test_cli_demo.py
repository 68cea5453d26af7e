"""End-to-end: the ``snakejax demo`` console command writes its figure and GIF."""

import json

from PIL import Image

from snakejax.cli import main


def test_demo_writes_figure_and_gif(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--seconds", "0.6"]) == 0
    printed = capsys.readouterr().out
    assert str(out / "side_view.png") in printed and str(out / "demo.gif") in printed
    with Image.open(out / "demo.gif") as gif:
        assert gif.n_frames >= 10
    with Image.open(out / "side_view.png") as png:
        assert png.size[0] > 500
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seconds"] > 0.5 and summary["max_penetration"] < 0.05


def test_demo_rejects_bad_dt(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--dt", "-1"]) == 2
    assert "--dt" in capsys.readouterr().err
