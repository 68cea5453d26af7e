"""``snakejax sweep``: plans resolved and validated at the boundary, points run on a real
2-worker Dask ``LocalCluster``, a worker killed mid-point (its point is re-run from its
checkpoint and ends exactly as an uninterrupted run), and a resumed sweep that keeps what was
finished."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from snakejax.cli import main
from snakejax.run.sweep import Draw, SweepPlan, field_effects, interval, point_id, read_table, sweep
from snakejax.train import TrainConfig, train

TINY = dict(population=4, march_time=0.4, max_pause=0.2, n_cycles=1, replicas=2, rescore=3, body="permeable")
"""Tiny points on the permeable body (its kernel builds fastest)."""


def _one_error(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip("\n").split("\n")
    assert len(err) == 1 and err[0].startswith("snakejax sweep: error: "), err
    return err[0]


# -- the plan ----------------------------------------------------------------------------------


def test_grid_random_and_seeds_make_every_point_once():
    plan = SweepPlan.make(TINY, grid={"strategy": "restart,metropolis", "n_nodes": [5, 9]},
                          random={"sigma0": "log:0.01:1", "cooling": "0.9:0.99"}, n_random=3, seeds=[0, 7])
    points = plan.points()
    assert len(points) == 2 * 2 * 3 * 2 and plan.swept == ("strategy", "n_nodes", "sigma0", "cooling")
    ids = {point_id(c) for _, c in points}
    assert len(ids) == len(points)  # every point its own folder
    for values, config in points:
        assert 0.01 <= config.sigma0 <= 1 and 0.9 <= config.cooling <= 0.99
        assert config.population == 4 and config.seed == values["seed"] and config.strategy == values["strategy"]
    # the draws are the sample seed's, the same for every grid point and seed
    draws = {(v["sigma0"], v["cooling"]) for v, _ in points}
    assert len(draws) == 3
    again = SweepPlan.make(TINY, grid={"strategy": "restart,metropolis", "n_nodes": [5, 9]},
                           random={"sigma0": "log:0.01:1", "cooling": "0.9:0.99"}, n_random=3, seeds=[0, 7])
    assert [c for _, c in again.points()] == [c for _, c in points]
    assert Draw.parse("population", "int:4:8").sample(np.random.default_rng(0), "population") in range(4, 9)
    assert Draw.parse("family", "wave,muscles").values == ("wave", "muscles")


def test_bad_plans_are_one_clear_error():
    with pytest.raises(ValueError, match="'populaton' is not a sweepable plan field"):
        SweepPlan.make(TINY, grid={"populaton": [4]})
    with pytest.raises(ValueError, match=r"sweep point population=0, seed=0: population must be a positive"):
        SweepPlan.make(TINY, grid={"population": [4, 0]}).points()
    with pytest.raises(ValueError, match="population: '4.5' is not an int"):
        SweepPlan.make(TINY, grid={"population": "4.5"})
    with pytest.raises(ValueError, match="swept twice"):
        SweepPlan.make(TINY, grid={"cooling": [0.9]}, random={"cooling": "0.8:0.9"}, n_random=2)
    with pytest.raises(ValueError, match="needs lo > 0"):
        SweepPlan.make(TINY, random={"sigma0": "log:0:1"}, n_random=2)
    with pytest.raises(ValueError, match=r"--points\) needs random"):
        SweepPlan.make(TINY, grid={"cooling": [0.9]}, n_random=2)
    with pytest.raises(ValueError, match="seeds=\\[...\\]"):
        SweepPlan.make(TINY, grid={"seed": [1, 2]})
    with pytest.raises(ValueError, match="rescore >= 2"):
        sweep(SweepPlan.make({**TINY, "rescore": 0}, grid={"cooling": [0.9]}), "/tmp/never")


def test_cli_bad_input_is_one_line_and_exit_2(capsys, tmp_path):
    out = ["--out", str(tmp_path / "s")]
    assert "nothing to sweep" in _one_error(capsys, ["sweep", *out])
    assert "'populaton' is not a plan field" in _one_error(capsys, ["sweep", *out, "--grid", "populaton=4,8"])
    assert "give FIELD=VALUE" in _one_error(capsys, ["sweep", *out, "--grid", "population"])
    assert "population=0" in _one_error(capsys, ["sweep", *out, "--grid", "population=4,0"])
    assert "--set population is also swept" in _one_error(
        capsys, ["sweep", *out, "--grid", "population=4,8", "--set", "population=8"])
    assert "--seeds" in _one_error(capsys, ["sweep", *out, "--grid", "cooling=0.9", "--seeds", "a"])
    assert "/proc" in _one_error(capsys, ["sweep", "--out", "/proc/s", "--grid", "cooling=0.9"])
    assert not (tmp_path / "s").exists()  # nothing was started


def test_interval_and_effects_are_the_t_interval_across_seeds():
    m, h = interval([1.0, 2.0, 3.0])
    assert m == 2.0 and h == pytest.approx(4.303 * 1.0 / np.sqrt(3), rel=1e-6)
    rows = [dict(a=a, seed=s, status="done", metric=float(a + s + 10 * b)) for a in (1, 2) for s in (0, 1, 2)
            for b in (0, 1)]
    eff = field_effects(rows, "a")
    # each seed's mean over b is a + s + 5; across seeds s = 0, 1, 2: mean a + 6, std 1
    assert [e[0] for e in eff] == [1, 2] and [e[1] for e in eff] == [7.0, 8.0] and all(e[3] == 3 for e in eff)
    np.testing.assert_allclose([e[2] for e in eff], 4.303 / np.sqrt(3), rtol=1e-6)


# -- on a Dask cluster -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    c = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                 env={"SNAKEJAX_THREADS": "1"})
    client = distributed.Client(c)
    yield client
    client.close()
    c.close()


def _kill_a_running_point(client, out, stop, killed):
    """Kill -9 the worker process of a point that has a checkpoint but no summary (mid-run)."""
    while not stop.is_set():
        for folder in sorted((out / "points").glob("*")):
            if (folder / "checkpoint.npz").exists() and not (folder / "summary.json").exists():
                key = f"snakejax-point-{folder.name}"
                for addr, keys in client.processing().items():
                    if key in keys:
                        pid = client.run(os.getpid, workers=[addr])[addr]
                        killed.append((folder.name, len((folder / "history.csv").read_text().splitlines()) - 1))
                        os.kill(pid, signal.SIGKILL)
                        return
        time.sleep(0.02)


def test_sweep_on_two_workers_survives_a_killed_worker_and_resumes(cluster, tmp_path, capsys):
    plan = SweepPlan.make({**TINY, "iterations": 40}, grid={"strategy": "restart,metropolis"}, seeds=[0, 1])
    out = tmp_path / "sweep"
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_a_running_point, args=(cluster, out, stop, killed), daemon=True)
    killer.start()
    lines = []
    try:
        result = sweep(plan, out, client=cluster, progress=lines.append)
    finally:
        stop.set()
        killer.join()
    assert killed, "no point was caught mid-run"
    name, done_at_kill = killed[0]
    assert 1 <= done_at_kill < 40
    assert result.ran == 4 and result.reused == 0 and lines[0].startswith("4 points: 0 finished earlier")
    assert [r["status"] for r in result.rows] == ["done"] * 4, result.rows
    # the killed point was re-run from its checkpoint and ends exactly as an uninterrupted run
    row = next(r for r in result.rows if r["point"] == name)
    summary = json.loads((out / "points" / name / "summary.json").read_text())
    assert summary["iterations"] == 40
    config = TrainConfig.from_dict(summary["config"])
    alone = train(config, tmp_path / "alone", progress=False, figures=False)
    assert alone["expected"] == summary["expected"] and alone["best_speed"] == summary["best_speed"]
    assert row["metric"] == summary["expected"]["mean"]
    # the table, its columns and the plot
    table = read_table(out / "sweep.csv")
    assert [r["point"] for r in table] == [point_id(c) for _, c in plan.points()]
    with open(out / "sweep.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert header[:3] == ["point", "strategy", "seed"] and "expected_mean" in header
    assert (out / "sweep.png").stat().st_size > 10_000
    assert json.loads((out / "sweep.json").read_text())["grid"] == {"strategy": ["restart", "metropolis"]}
    # the same sweep again keeps every point; a larger one runs only the new seed's points
    again = sweep(plan, out, client=cluster)
    assert again.ran == 0 and again.reused == 4 and again.rows == result.rows
    bigger = dataclasses.replace(plan, seeds=(0, 1, 2))
    more = sweep(bigger, out, client=cluster)
    assert more.ran == 2 and more.reused == 4 and len(more.rows) == 6
    assert more.rows[:2] == result.rows[:2] and more.rows[3:5] == result.rows[2:]


def test_cli_sweep_on_a_running_scheduler(cluster, tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["sweep", "--out", str(out), "--scheduler", cluster.scheduler.address, "--grid", "cooling=0.9,0.99",
            "--set", "population=4", "--set", "iterations=2", "--set", "march_time=0.4", "--set", "max_pause=0.2",
            "--set", "n_cycles=1", "--set", "replicas=2", "--set", "rescore=3", "--set", "body=permeable", "--json"]
    assert main(argv) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["ran"] == 2 and [r["cooling"] for r in got["rows"]] == [0.9, 0.99]
    assert all(r["status"] == "done" and np.isfinite(r["metric"]) for r in got["rows"])
    assert main(argv[:-1]) == 0  # again, as text: nothing to run
    text = capsys.readouterr().out
    assert "2 points: 0 run now, 2 kept" in text and "best point by expected: cooling=" in text
