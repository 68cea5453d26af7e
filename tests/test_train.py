"""End-to-end ``snakejax train``: artifacts, JSON output, resume after a kill, bad checkpoints."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from PIL import Image

from snakejax.cli import main

TINY = ["--population", "4", "--iterations", "3", "--march-time", "0.4", "--max-pause", "0.2", "--cycles", "2"]
ENV = {**os.environ, "MPLBACKEND": "Agg"}


def _history(run):
    rows = (pathlib.Path(run) / "history.csv").read_text().strip().splitlines()
    header = rows[0].split(",")
    keep = [i for i, h in enumerate(header) if h != "wall_time"]
    return [[r.split(",")[i] for i in keep] for r in rows[1:]]


def test_tiny_train_writes_every_artifact(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", *TINY, "--out", str(run), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["run_dir"] == str(run)
    assert pathlib.Path(out["best_controller"]).exists()
    for name in ("config.json", "checkpoint.npz", "history.csv", "best_controller.json", "learning_curve.png",
                 "controls.png", "gait.png", "gait.gif", "summary.json"):
        assert (run / name).stat().st_size > 0, name
    with Image.open(run / "gait.gif") as gif:
        assert gif.n_frames > 5
    hist = _history(run)
    assert len(hist) == 3
    best = [float(r[1]) for r in hist]
    assert best == sorted(best)  # the best never gets worse
    assert out["best_speed"] == pytest.approx(best[-1])
    r = [float(r[5]) for r in hist]
    np.testing.assert_allclose(r, 0.99 ** np.arange(1, 4), rtol=1e-6)
    # The learned controller is a valid file for `snakejax evaluate`.
    assert main(["evaluate", "--controller", out["best_controller"], "--json"]) == 0
    # The same folder cannot be reused without --resume.
    assert main(["train", *TINY, "--out", str(run)]) == 2


def test_resume_after_kill_equals_uninterrupted(tmp_path):
    args = ["--population", "4", "--iterations", "6", "--march-time", "0.4", "--max-pause", "0.2", "--cycles", "1",
            "--no-figures", "--seed", "7"]
    cmd = [sys.executable, "-m", "snakejax.cli", "train", *args]
    full, killed = tmp_path / "full", tmp_path / "killed"
    subprocess.run([*cmd, "--out", str(full)], check=True, env=ENV, capture_output=True)
    proc = subprocess.Popen([*cmd, "--out", str(killed)], env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline:
        hist = killed / "history.csv"
        if hist.exists() and len(hist.read_text().strip().splitlines()) >= 3:  # header + 2 iterations
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(_history(killed))
    assert 2 <= done < 6, "the kill must land mid-run"
    assert main(["train", "--resume", str(killed), "--json"]) == 0
    assert _history(killed) == _history(full)
    a = json.loads((full / "best_controller.json").read_text())["params"]
    b = json.loads((killed / "best_controller.json").read_text())["params"]
    assert a == b


def test_corrupt_or_mismatched_checkpoint_is_reported(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", *TINY, "--iterations", "1", "--out", str(run), "--no-figures"]) == 0
    cfg = json.loads((run / "config.json").read_text())
    cfg["population"] = 8
    (run / "config.json").write_text(json.dumps(cfg))
    assert main(["train", "--resume", str(run)]) == 2
    assert "does not match" in capsys.readouterr().err
    cfg["population"] = 4
    (run / "config.json").write_text(json.dumps(cfg))
    (run / "checkpoint.npz").write_bytes(b"not a checkpoint")
    assert main(["train", "--resume", str(run)]) == 2
    assert "corrupt checkpoint" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_multi_slope_objective_aggregates(tmp_path):
    from snakejax.control.controller import lee2009
    from snakejax.train import TrainConfig, Trainer

    timing = dict(march_time=0.4, max_pause=0.2, n_cycles=1)
    both = Trainer(TrainConfig(slope=0.0, extra_slopes=(0.2,), **timing))
    flat = Trainer(TrainConfig(slope=0.0, **timing))
    up = Trainer(TrainConfig(slope=0.2, **timing))
    worst = Trainer(TrainConfig(slope=0.0, extra_slopes=(0.2,), aggregate="min", **timing))
    theta = np.stack([lee2009(), lee2009()])
    s_both, v_both = both.evaluate(theta)
    s_flat, _ = flat.evaluate(theta)
    s_up, _ = up.evaluate(theta)
    s_min, _ = worst.evaluate(theta)
    np.testing.assert_allclose(s_both, (s_flat + s_up) / 2, rtol=1e-6)
    np.testing.assert_allclose(s_min, np.minimum(s_flat, s_up), rtol=1e-6)
    assert v_both.all()
    with pytest.raises(ValueError, match="aggregate"):
        TrainConfig(aggregate="median")
    cfg_path = tmp_path / "config.json"
    import dataclasses

    cfg_path.write_text(json.dumps(dataclasses.asdict(TrainConfig(extra_slopes=(0.1, 0.2)))))
    assert TrainConfig.from_json(cfg_path) == TrainConfig(extra_slopes=(0.1, 0.2))


def test_replicas_average_nudged_copies():
    from snakejax.control.controller import lee2009
    from snakejax.train import TrainConfig, Trainer

    timing = dict(march_time=0.4, max_pause=0.2, n_cycles=1)
    theta = np.stack([lee2009(), lee2009()])
    plain = Trainer(TrainConfig(**timing))
    exact = Trainer(TrainConfig(replicas=3, replica_noise=0.0, **timing))
    noisy = Trainer(TrainConfig(replicas=3, replica_noise=1e-3, **timing))
    s0, _ = plain.evaluate(theta)
    np.testing.assert_allclose(exact.evaluate(theta)[0], s0, rtol=1e-6)  # zero noise: same score
    s1, v1 = noisy.evaluate(theta, iteration=2)
    s2, _ = noisy.evaluate(theta, iteration=2)
    np.testing.assert_array_equal(s1, s2)  # nudges are keyed by (seed, iteration)
    assert v1.all() and s1.shape == (2,)
    with pytest.raises(ValueError, match="replicas"):
        TrainConfig(replicas=0)


@pytest.mark.slow
def test_animate_cli_renders_a_gif(tmp_path, capsys):
    gif = tmp_path / "lee.gif"
    assert main(["animate", "lee2009", "--out", str(gif)]) == 0
    with Image.open(gif) as im:
        assert im.n_frames > 50
    assert (tmp_path / "lee.png").exists()


def test_the_recorded_motion_is_the_scored_one():
    from snakejax.control.controller import lee2009
    from snakejax.control.gait import GaitConfig
    from snakejax.task.evaluate import evaluate, evaluate_trajectory
    from snakejax.task.objective import ObjectiveConfig

    cfg = ObjectiveConfig(gait=GaitConfig(march_time=0.6, max_pause=0.3), n_cycles=2)
    scored = evaluate(lee2009(), config=cfg)
    _, again, states = evaluate_trajectory(lee2009(), config=cfg)
    assert float(again.distance) == float(scored.distance)  # bit for bit: the picture is the scored run
    assert states.pos.shape[0] == 3 and states.batch_shape[0] > 20  # frames are the batch axis (time)
