"""End-to-end ``snakejax train``: artifacts, progress, resume after a kill, extending a run,
the run folder's lock, bad checkpoints, the config's checks.  No test waits on the clock: they
wait on files, pipes and process exits."""

import dataclasses
import fcntl
import json
import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

import snakejax as sj
from snakejax.cli import main

TINY = ["--population", "4", "--iterations", "3", "--march-time", "0.4", "--max-pause", "0.2", "--cycles", "2",
        "--replicas", "2", "--rescore", "3", "--body", "permeable"]
"""A tiny run on the permeable body (its kernel builds fastest; the solid default is tested on its own)."""
ENV = {**os.environ, "MPLBACKEND": "Agg"}


def _history(run):
    rows = (pathlib.Path(run) / "history.csv").read_text().strip().splitlines()
    header = rows[0].split(",")
    keep = [i for i, h in enumerate(header) if h != "wall_time"]
    return [[r.split(",")[i] for i in keep] for r in rows[1:]]


def test_tiny_train_writes_every_artifact(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", *TINY, "--out", str(run)]) == 0
    printed = capsys.readouterr()
    # Progress a person can follow (stderr), then a summary of what was written (stdout).
    err = printed.err
    assert err.index("compiling") < err.index("iter 1/3") < err.index("iter 3/3") < err.index("writing figures and GIF")
    assert all(word in err for word in ("elapsed", "ETA", "best", "evals/s"))
    out = json.loads((run / "summary.json").read_text())
    assert out["run_dir"] == str(run)
    listed = [line.strip() for line in printed.out.splitlines() if line.startswith("  ")]
    for name in ("config.json", "checkpoint.npz", "history.csv", "best_controller.json", "learning_curve.png",
                 "controls.png", "gait.png", "gait.gif", "view.html", "summary.json"):
        assert str(run / name) in listed, name
    assert out["artifacts"] == listed[:-2]
    rerun, command = listed[-2:]
    assert rerun == f"snakejax evaluate {run}"
    assert command == (f"snakejax evaluate {run / 'best_controller.json'} --nudges 16 --nudge-scale 0.0001 "
                       "--march-time 0.4 --max-pause 0.2 --cycles 2")
    assert "one draw of a chaotic objective" in printed.out
    assert "expected speed (fresh re-score, 3/3 nudged copies)" in printed.out
    assert out["objective"] == "expected" and out["expected"]["copies"] == 3
    assert np.isfinite([out["expected"]["mean"], out["expected"]["se"], out["best_se"]]).all()
    assert pathlib.Path(out["best_controller"]).exists()
    for name in ("config.json", "checkpoint.npz", "history.csv", "best_controller.json", "learning_curve.png",
                 "controls.png", "gait.png", "gait.gif", "view.html", "summary.json"):
        assert (run / name).stat().st_size > 0, name
    with Image.open(run / "gait.gif") as gif:
        assert gif.n_frames > 5
    hist = _history(run)
    assert len(hist) == 3
    best = [float(r[1]) for r in hist]
    assert best == sorted(best)  # the best never gets worse
    assert out["best_speed"] == pytest.approx(best[-1])
    header = [h for h in (run / "history.csv").read_text().splitlines()[0].split(",") if h != "wall_time"]
    r = [float(row[header.index("r")]) for row in hist]
    np.testing.assert_allclose(r, 0.99 ** np.arange(1, 4), rtol=1e-6)
    # `snakejax evaluate RUN_DIR` re-scores with the run's plan: the printed expected speed, bit for bit;
    # the same from Python with the plan in summary.json.
    assert main([*rerun.split()[1:], "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["expected"] == out["expected"]
    from snakejax.train import TrainConfig, Trainer

    saved = sj.load_controller(run / "best_controller.json")
    assert Trainer(TrainConfig.from_dict(out["config"])).rescore(saved.params) == out["expected"]
    assert main([*rerun.split()[1:]]) == 0
    assert f"{out['expected']['mean']:.4f} ± {out['expected']['se']:.3f}" in capsys.readouterr().out
    assert main(["evaluate", str(run), "--slope", "0.1"]) == 2  # the plan is the run's: one line names the flag
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--slope cannot change it" in err[0]
    # The learned controller is a valid file for `snakejax evaluate`, with the command printed.
    assert main([*command.split()[1:], "--json"]) == 0
    scored = json.loads(capsys.readouterr().out)
    assert scored["nudged"]["count"] == 16 and scored["nudged"]["scale"] == 1e-4
    # The 3D page shows the best controller on the run's task, with the score the command it names gives.
    page = (run / "view.html").read_text(encoding="utf-8")
    data = json.loads(re.search(r'<script type="application/json" id="snakejax-data">(.*?)</script>', page, re.S)[1])
    cmd = data["evaluate"].split()
    assert cmd[cmd.index("--march-time") + 1] == "0.4" and cmd[cmd.index("--cycles") + 1] == "2"
    assert main([*cmd[1:], "--json"]) == 0
    assert data["worms"][0]["outcome"]["completed"]
    assert data["worms"][0]["outcome"]["score"] == json.loads(capsys.readouterr().out)["score"]
    # The same folder cannot be reused without --resume.
    assert main(["train", *TINY, "--out", str(run)]) == 2


def test_resume_after_kill_equals_uninterrupted(tmp_path):
    """Kill a run mid-way (SIGKILL, no clean-up) and resume it: the result is bit for bit that of
    a run never interrupted.  The child is asked for far more iterations than it will get to, so
    the kill lands mid-run however fast or slow the machine; it is killed once its progress line
    (printed after each checkpoint) says 2 iterations are saved, and no deadline is involved."""
    # The permeable body: the kernel of test_resume_extends_a_finished_run_exactly (one build for both).
    args = ["--population", "4", "--march-time", "0.4", "--max-pause", "0.2", "--cycles", "1", "--no-figures",
            "--seed", "7", "--replicas", "2", "--rescore", "2", "--body", "permeable"]
    full, killed = tmp_path / "full", tmp_path / "killed"
    cmd = [sys.executable, "-m", "snakejax.cli", "train", *args, "--iterations", "1000", "--out", str(killed)]
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    seen = []
    for line in proc.stderr:  # ends when the child does
        seen.append(line)
        if " iter 2/1000 " in line:
            break
    proc.kill()
    proc.wait()
    proc.stderr.close()
    assert seen and " iter 2/1000 " in seen[-1], "the child ended before 2 iterations:\n" + "".join(seen)
    with np.load(killed / "checkpoint.npz") as z:
        done = int(z["state_iteration"])
    assert 2 <= done < 1000 and len(_history(killed)) == done
    # The lock died with the child; the resumed run ends one iteration after the kill.
    n = str(done + 1)
    assert main(["train", "--resume", str(killed), "--iterations", n, "--json"]) == 0
    assert main(["train", *args, "--iterations", n, "--out", str(full), "--json"]) == 0
    assert len(_history(full)) == done + 1
    assert _history(killed) == _history(full)
    a = json.loads((full / "best_controller.json").read_text())["params"]
    b = json.loads((killed / "best_controller.json").read_text())["params"]
    assert a == b


def test_resume_extends_a_finished_run_exactly(tmp_path, capsys, monkeypatch):
    """A finished 2-iteration run resumed with --iterations 3 ends exactly as a 3-iteration run;
    other flags typed on --resume must equal the run's; every file goes through a temporary
    file of this process's own (its pid in the name) renamed into place."""
    base = ["--population", "4", "--march-time", "0.4", "--max-pause", "0.2", "--cycles", "1", "--no-figures",
            "--seed", "3", "--body", "permeable"]
    full, part = tmp_path / "full", tmp_path / "part"
    renames = []
    real_replace = os.replace

    def spy(src, dst):
        renames.append((pathlib.Path(src), pathlib.Path(dst)))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    assert main(["train", *base, "--iterations", "3", "--out", str(full), "--json"]) == 0
    assert main(["train", *base, "--iterations", "2", "--out", str(part), "--json"]) == 0
    assert len(_history(part)) == 2
    capsys.readouterr()
    # Typed flags equal to the run's are fine (0.40 is 0.4); --iterations extends the run.
    assert main(["train", "--resume", str(part), "--iterations", "3", "--population", "4", "--march-time", "0.40",
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["iterations"] == 3 and json.loads((part / "config.json").read_text())["iterations"] == 3
    assert _history(part) == _history(full)
    a = json.loads((full / "best_controller.json").read_text())["params"]
    b = json.loads((part / "best_controller.json").read_text())["params"]
    assert a == b
    assert summary["best_speed"] == json.loads((full / "summary.json").read_text())["best_speed"]
    # Temporary files: named with this pid, renamed over their final names, none left behind.
    assert {dst.name for _, dst in renames} >= {"config.json", "checkpoint.npz", "history.csv",
                                                 "best_controller.json", "summary.json"}
    for src, dst in renames:
        assert src.parent == dst.parent and str(os.getpid()) in src.name and src.name != dst.name
    assert not [p for p in tmp_path.rglob("*") if ".tmp" in p.name]
    # Conflicting flags are refused, in one line naming the flag, the value typed and the run's.
    for argv, words in ((["--population", "8"], ["--population 8", "run's 4"]),
                        (["--seed", "4", "--iterations", "5"], ["--seed 4", "run's 3"]),
                        (["--march-time", "0.5"], ["--march-time 0.5", "run's 0.4"]),
                        (["--slope", "0.1"], ["--slope 0.1", "run's 0.0"]),
                        (["--steer"], ["--steer on", "run's off"]),
                        (["--iterations", "2"], ["has done 3 iterations", "--iterations 2"])):
        assert main(["train", "--resume", str(part), *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and all(w in err for w in words), err
    assert _history(part) == _history(full)  # untouched by the refusals


def test_a_second_writer_is_refused_while_the_folder_is_locked(tmp_path, capsys):
    """While another process holds the run folder's lock, ``snakejax train`` into it (new or
    --resume) stops at once with one line naming the holder's pid; the folder is untouched."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")
    holder = ("import fcntl, os, sys\n"
              "fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)\n"
              "fcntl.flock(fd, fcntl.LOCK_EX)\n"
              "os.write(fd, str(os.getpid()).encode())\n"
              "print('locked', flush=True)\n"
              "sys.stdin.read()\n")
    child = subprocess.Popen([sys.executable, "-c", holder, str(run / ".lock")], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "locked"  # waits for the child to hold the lock
        for argv in (["train", *TINY, "--out", str(run)], ["train", "--resume", str(run)]):
            assert main(argv) == 2
            err = capsys.readouterr().err.strip()
            assert len(err.splitlines()) == 1 and f"in use by another snakejax train (pid {child.pid})" in err, err
    finally:
        child.stdin.close()
        child.wait()
    assert sorted(p.name for p in run.iterdir()) == [".lock", "config.json"]
    # The same lock, taken in this process: a second holder (another open file) is refused.
    from snakejax.train import RunFolderBusy, lock_run_folder

    with lock_run_folder(run):
        assert (run / ".lock").read_text().strip() == str(os.getpid())
        with pytest.raises(RunFolderBusy, match=f"pid {os.getpid()}"):
            with lock_run_folder(run):
                pass
        fd = os.open(run / ".lock", os.O_RDWR)
        with pytest.raises(BlockingIOError):
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.close(fd)
    with lock_run_folder(run):  # released on leaving
        pass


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

    timing = dict(march_time=0.4, max_pause=0.2, n_cycles=1, body="permeable")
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

    timing = dict(march_time=0.4, max_pause=0.2, n_cycles=1, body="permeable")
    theta = np.stack([lee2009(), lee2009()])
    plain = Trainer(TrainConfig(replicas=1, **timing))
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


def test_config_takes_numpy_and_jax_scalars_and_checks_plausibility():
    import jax.numpy as jnp

    import snakejax
    from snakejax.train import TrainConfig

    cfg = TrainConfig(population=np.int64(8), iterations=np.int32(2), seed=np.uint8(1), slope=np.float32(0.25),
                      extra_slopes=np.array([0.5]), cooling=jnp.float32(0.5), friction=np.float64(0.75),
                      steer=np.bool_(False))
    assert cfg == TrainConfig(population=8, iterations=2, seed=1, slope=0.25, extra_slopes=(0.5,), cooling=0.5,
                              friction=0.75)
    assert type(cfg.population) is int and type(cfg.slope) is float and type(cfg.steer) is bool
    json.dumps(dataclasses.asdict(cfg))  # config.json holds plain numbers
    assert cfg.digest() == TrainConfig(population=8, iterations=2, seed=1, slope=0.25, extra_slopes=(0.5,),
                                       cooling=0.5, friction=0.75).digest()
    for kwargs, words in ((dict(population=np.int64(0)), "population must be a positive integer, got 0"),
                          (dict(population=8.0), "population must be an integer, got 8.0"),
                          (dict(population=True), "population must be an integer"),
                          (dict(cooling=np.float32(2.0)), "cooling must lie in [0, 1], got 2.0"),
                          (dict(slope=np.float64(1.5)), "slope 1.5 is beyond the friction cone (friction 1.0)"),
                          (dict(slope=-0.5, friction=np.float64(0.25)), "slope -0.5 is beyond the friction cone"),
                          (dict(extra_slopes=(0.1, 3.0)), "slope 3.0 is beyond the friction cone")):
        with pytest.raises(ValueError) as e:
            TrainConfig(**kwargs)
        assert words in str(e.value) and "np." not in str(e.value), str(e.value)
    # The package exports the job: snakejax.TrainConfig and snakejax.train(config, out).
    assert snakejax.TrainConfig is TrainConfig and callable(snakejax.train)
    assert {"train", "TrainConfig"} <= set(snakejax.__all__)


def test_snakejax_train_calls_the_job(monkeypatch):
    import snakejax
    import snakejax.train as job

    monkeypatch.setattr(job, "train", lambda *a, **k: ("trained", a, k))
    assert snakejax.train("cfg", "out", figures=False) == ("trained", ("cfg", "out"), {"figures": False})
    assert snakejax.train.TrainConfig is job.TrainConfig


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
    from snakejax.engine.evaluate import evaluate, evaluate_trajectory
    from snakejax.physics.simulate import DEFAULT_DT
    from snakejax.task.objective import ObjectiveConfig

    cfg = ObjectiveConfig(gait=GaitConfig(march_time=0.6, max_pause=0.3), n_cycles=2)
    scored = evaluate(lee2009(), config=cfg)
    # Every step recorded, as the figures record (one kernel build for both).
    _, again, states = evaluate_trajectory(lee2009(), config=cfg, frame_dt=DEFAULT_DT)
    assert float(again.distance) == float(scored.distance)  # bit for bit: the picture is the scored run
    assert states.pos.shape[0] == 3 and states.batch_shape[0] > 20  # frames are the batch axis (time)


def test_common_nudges_compare_candidates_on_the_same_noise(tmp_path):
    """The default objective: each candidate the mean of itself and R−1 nudged copies, the
    nudges common to the iteration's candidates (two equal candidates score equally; with
    independent nudges they do not), with a standard error; the fresh re-score draws copies
    the search never saw and is reproducible."""
    from snakejax.control.controller import lee2009
    from snakejax.train import TrainConfig, Trainer

    timing = dict(march_time=0.4, max_pause=0.2, n_cycles=1, replica_noise=1e-3, body="permeable")
    theta = np.stack([lee2009(), lee2009()])
    assert TrainConfig().replicas > 1 and TrainConfig().common_nudges
    common = Trainer(TrainConfig(replicas=3, rescore=3, **timing))
    alone = Trainer(TrainConfig(replicas=3, common_nudges=False, **timing))
    m, ok, se = common.score(theta, iteration=1)
    assert ok.all() and m[0] == m[1] and se[0] == se[1] and np.isfinite(se).all() and se[0] > 0
    m2, _, _ = alone.score(theta, iteration=1)
    assert m2[0] != m2[1]
    r1, r2 = common.rescore(theta[0]), common.rescore(theta[0])
    assert r1 == r2 and r1["copies"] == 3 and r1["valid_copies"] == 3
    nominal = Trainer(TrainConfig(replicas=1, **timing)).evaluate(theta[:1])[0][0]
    assert r1["nominal"] == nominal and np.isfinite([r1["mean"], r1["std"], r1["se"]]).all()
    # fresh copies: not the training iteration's copies
    assert all(r1["mean"] != common.score(theta[:1], iteration=i)[0][0] for i in range(4))
    # a run folder written before common nudges existed resumes with independent nudges
    cfg = tmp_path / "config.json"
    d = dataclasses.asdict(TrainConfig(replicas=3, **timing))
    del d["common_nudges"], d["rescore"], d["sigma0"]
    cfg.write_text(json.dumps(d))
    old = TrainConfig.from_json(cfg)
    assert not old.common_nudges and old.digest() == dataclasses.replace(old, rescore=0).digest()


@pytest.mark.parametrize("strategy", ["cma-es", "snes"])
def test_evolution_strategies_train_and_extend_exactly(tmp_path, strategy):
    """evosax CMA-ES / SNES on the training loop: a run extended with --iterations ends exactly
    as one asked for that many (the evosax state is checkpointed)."""
    pytest.importorskip("evosax")
    base = ["--strategy", strategy, "--population", "6", "--march-time", "0.4", "--max-pause", "0.2", "--cycles", "1",
            "--replicas", "2", "--rescore", "2", "--no-figures", "--json", "--body", "permeable"]
    full, part = tmp_path / "full", tmp_path / "part"
    assert main(["train", *base, "--iterations", "3", "--out", str(full)]) == 0
    assert main(["train", *base, "--iterations", "2", "--out", str(part)]) == 0
    assert main(["train", "--resume", str(part), "--iterations", "3", "--json"]) == 0
    assert _history(full) == _history(part)
    a, b = (json.loads((r / "best_controller.json").read_text()) for r in (full, part))
    assert a["params"] == b["params"]
    summary = json.loads((full / "summary.json").read_text())
    assert summary["config"]["strategy"] == strategy and summary["expected"]["copies"] == 2


@pytest.mark.parametrize("family", [pytest.param("joints", marks=pytest.mark.slow), "wave"])
def test_controller_families_train_to_a_file_that_scores_as_trained(tmp_path, family):
    """--family joints (a muscle per joint) and wave (a shared profile with a lag per joint):
    the run's controller file has the family's layout and scores what the re-score calls its
    nominal."""
    import snakejax as sj

    run = tmp_path / family
    assert main(["train", *TINY[:4], "--iterations", "2", "--march-time", "0.4", "--max-pause", "0.2", "--cycles", "1",
                 "--family", family, "--replicas", "2", "--rescore", "2", "--no-figures", "--json", "--out",
                 str(run)]) == 0
    saved = sj.load_controller(run / "best_controller.json")
    assert saved.spec.n_muscles == 9 and saved.layout.wave == (family == "wave")
    assert saved.layout.n_params == (9 + 2 if family == "wave" else 9 * 9 + 1)
    summary = json.loads((run / "summary.json").read_text())
    cfg = sj.ObjectiveConfig(gait=sj.GaitConfig(march_time=0.4, max_pause=0.2), n_cycles=1)
    score = sj.evaluate(saved.params[None], spec=saved.spec, layout=saved.layout, config=cfg).score
    assert float(np.asarray(score)[0]) == summary["expected"]["nominal"]


def test_model_ranges_give_every_copy_its_own_model(tmp_path):
    """``model_ranges``: every copy (the unnudged one too) runs a model drawn from the ranges,
    common to all candidates of an iteration and repeated on a resume; no extra cost; the
    re-score's nominal is the model itself; runs from before the option load, retired options
    are refused naming their replacement."""
    import snakejax as sj
    from snakejax.control.controller import lee2009
    from snakejax.train import TrainConfig, Trainer

    timing = dict(march_time=0.4, max_pause=0.2, n_cycles=1, replicas=3, replica_noise=0.0, body="permeable")
    theta = np.stack([lee2009(), lee2009() * 0.9 + 0.05])
    varied = Trainer(TrainConfig(model_ranges="stiffness=0.05:1,torque=0.8:1.2", **timing))
    plain = Trainer(TrainConfig(**timing))
    assert varied.config.model_ranges == "stiffness=0.05:1,torque=0.8:1.2"
    assert varied.steps_per_candidate == plain.steps_per_candidate
    got, ok = varied.evaluate(theta, iteration=2)
    assert np.array_equal(got, varied.evaluate(theta, iteration=2)[0]) and ok.all()
    # what it does, spelled out: three models drawn from (seed, iteration), each copy its own
    rng = np.random.default_rng([0, 2, 0x30DE1])
    draws = varied.model_ranges.draw(rng, 3)
    per_copy = [np.asarray(sj.evaluate(theta, config=varied.objective, variation=draws[r]).score, np.float64)
                for r in range(3)]
    np.testing.assert_array_equal(got, np.mean(per_copy, 0))
    assert not np.array_equal(got, plain.evaluate(theta, iteration=2)[0])
    res = varied.rescore(theta[0])
    assert res["model_ranges"] == varied.config.model_ranges
    assert res["nominal"] == float(np.asarray(sj.evaluate(theta[:1], config=varied.objective).score)[0])
    assert TrainConfig(model_ranges="shipped").model_ranges == sj.SHIPPED_RANGES.text()
    assert TrainConfig().physics_record()["model_ranges"] == "none"
    with pytest.raises(ValueError, match="model_ranges: .*is not name=lo:hi"):
        TrainConfig(model_ranges="softness=0.1:1")
    path = pathlib.Path(tmp_path) / "config.json"
    old = {k: v for k, v in dataclasses.asdict(TrainConfig()).items() if k != "model_ranges"}
    path.write_text(json.dumps({**old, "model_variants": False, "soft_contact": 1.0}))
    assert TrainConfig.from_json(path).model_ranges == "none"
    for retired, value in (("model_variants", True), ("soft_contact", 0.04)):
        path.write_text(json.dumps({**old, retired: value}))
        with pytest.raises(ValueError, match=f"{retired} is no longer an option: .*replaced by model_ranges"):
            TrainConfig.from_json(path)


def test_init_warm_starts_a_run_from_a_controller_file(tmp_path, capsys):
    """``--init CONTROLLER``: the run's config holds the start's parameters, Metropolis's first
    chain scores exactly the file's controller, a controller of another family is refused naming
    both layouts, and a resume with another ``--init`` is refused."""
    import snakejax as sj

    src = sj.load_controller("docs/controllers/slope02_wave_seed1.json")
    run = tmp_path / "warm"
    args = ["--population", "4", "--iterations", "1", "--march-time", "0.4", "--max-pause", "0.2", "--cycles", "1",
            "--replicas", "1", "--rescore", "0", "--family", "wave", "--strategy", "metropolis", "--no-figures",
            "--body", "permeable"]
    assert main(["train", *args, "--init", "docs/controllers/slope02_wave_seed1.json", "--json", "--out", str(run)]) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["init"] == [float(x) for x in src.params]
    hist = (run / "history.csv").read_text().splitlines()
    cfg = sj.ObjectiveConfig(gait=sj.GaitConfig(march_time=0.4, max_pause=0.2), n_cycles=1)
    own = float(np.asarray(sj.evaluate(src.params[None], spec=src.spec, layout=src.layout, config=cfg).score)[0])
    best = float(dict(zip(hist[0].split(","), hist[1].split(","), strict=True))["best_speed"])
    assert best >= np.float32(own)  # chain 0 is the file's controller itself
    capsys.readouterr()
    assert main(["train", *args, "--family", "muscles", "--init", "docs/controllers/slope02_wave_seed1.json",
                 "--out", str(tmp_path / "other")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--init docs/controllers/slope02_wave_seed1.json: a 11-parameter wave" in err
    assert "needs 28 parameters" in err
    assert main(["train", "--resume", str(run), "--init", "lee2009"]) == 2
    assert "--init lee2009" in capsys.readouterr().err
    with pytest.raises(ValueError, match="init has 3 parameters"):
        sj.TrainConfig(init=(0.5, 0.5, 1.0))


def test_pitch_wave_family_plays_the_wave_on_the_pitch_muscles_only():
    """--family pitch-wave: on the pitch-yaw worm (5 pitch, 4 yaw muscles) one profile, period,
    lag and 4 steering gains; the yaw muscles are silent; on a pitch-only worm it is refused."""
    import snakejax as sj

    config = sj.TrainConfig(family="pitch-wave", joints="pitch-yaw", steer=True)
    spec, layout = config.worm_spec(), config.layout()
    assert spec.n_muscles == 9 and spec.yaw_muscles == (5, 6, 7, 8)
    assert layout.wave and layout.silent_muscles == spec.yaw_muscles == layout.steer_muscles
    assert layout.n_params == 9 + 2 + 4
    with pytest.raises(ValueError, match="family 'pitch-wave' plays the wave on the pitch joints"):
        sj.TrainConfig(family="pitch-wave")


def test_body_option_builds_the_named_body_and_checks_its_step(tmp_path):
    """``--body solid`` trains the solid worm (self-collision, one-sided stiff stops) and refuses a
    step its stops cannot take; a run folder from before the option loads as the permeable body;
    a permeable gait is a valid warm start for a solid run (same parameters)."""
    import snakejax as sj
    from snakejax.cli.train import _init_params
    from snakejax.train import TrainConfig

    solid = TrainConfig(body="solid", family="wave").worm_spec()
    assert solid.self_collision and solid.stop_law == "one-sided" and solid.body == "solid"
    assert solid == sj.WormSpec(n_muscles=9).with_body("solid")
    assert TrainConfig().worm_spec().body == "solid"
    with pytest.raises(ValueError, match="too long for the solid body"):
        TrainConfig(body="solid", dt=2e-3)
    with pytest.raises(ValueError, match="body must be one of"):
        TrainConfig(body="rubber")
    with pytest.raises(ValueError, match="body must be one of"):
        sj.WormSpec().with_body("rubber")
    old = {k: v for k, v in dataclasses.asdict(TrainConfig()).items() if k != "body"}
    path = pathlib.Path(tmp_path) / "config.json"
    path.write_text(json.dumps(old))
    assert TrainConfig.from_json(path).body == "permeable"
    params = _init_params("docs/controllers/slope02_wave_seed1.json", TrainConfig(body="solid", family="wave"))
    assert np.array_equal(params, sj.load_controller("docs/controllers/slope02_wave_seed1.json").params)
