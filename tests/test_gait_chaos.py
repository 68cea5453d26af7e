"""Chaos of a gait on its own objective (snakejax.task.chaos.gait_chaos, snakejax evaluate --chaos)."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax.cli import main
from snakejax.control.gait import GaitConfig
from snakejax.engine.ground import ground_system
from snakejax.task.chaos import gait_chaos

SMALL = sj.WormSpec(n_segments=3, n_muscles=1, muscle_map=((1.0,), (1.0,)))
SHORT = sj.ObjectiveConfig(gait=GaitConfig(march_time=0.3, max_pause=0.2), n_cycles=2)
DT = 5e-4


def _chaos(theta, **kw):
    system = ground_system(SMALL, sj.ContactParams(), sj.Plane(0.0), jnp.float64)
    n = -(-sj.horizon_steps(SHORT, DT) // 100) * 100
    return gait_chaos(system, theta, DT, n, sj.ControllerLayout(n_muscles=1), SHORT, **kw)


def test_a_resting_worm_forgets_its_perturbations_and_a_marching_one_amplifies_them():
    """No torque (every weight ½): the worm lies on the ground, its damped joints and contacts
    absorb any start perturbation of its shape and velocities, so the exponent is negative and
    the amplification below 1, and the mean speed does not depend on a controller that makes
    no torque.  Driven by a strong tent program the same worm's perturbations grow faster (the
    march feeds energy into them) and its speed depends on the controller."""
    layout = sj.ControllerLayout(n_muscles=1)
    rest = np.full(layout.n_params, 0.5)
    rest[-1] = 0.5  # the period (s)
    march = np.asarray([1.0, 0.0] * (layout.n_nodes // 2) + [1.0] * (layout.n_nodes % 2) + [0.5])
    r, a = _chaos(rest, directions=3, seed=1), _chaos(march, directions=3, seed=1)
    for c in (r, a):
        assert not c.blew_up
        assert c.state_norm.shape == (3, c.time.size) and np.all(np.isfinite(c.state_norm))
        assert c.amplification == pytest.approx(np.exp(c.lyapunov * c.time[-1]), rel=0.01)
    assert r.lyapunov < 0 and r.amplification < 1
    assert np.all(r.grad_norm[r.time > 0.05] < 1e-6)
    assert a.lyapunov > r.lyapunov
    assert np.all(a.grad_norm[a.time > 0.05] > 1e-5)


def test_evaluate_reports_chaos_and_refuses_bad_counts(capsys, tmp_path):
    layout = sj.ControllerLayout(n_muscles=1)
    theta = np.asarray([1.0, 0.0] * (layout.n_nodes // 2) + [1.0] * (layout.n_nodes % 2) + [0.5])
    path = tmp_path / "small.json"
    sj.save_controller(path, theta, layout=layout, spec=SMALL, name="small")  # a small worm: a short compile
    argv = ["evaluate", str(path), "--march-time", "0.3", "--max-pause", "0.2", "--cycles", "2", "--chaos", "1",
            "--json"]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    ch = res["chaos"]
    assert ch["directions"] == 1 and not ch["blew_up"]
    assert np.isfinite(ch["lyapunov_per_s"]) and ch["gradient_growth"] > 0
    assert ch["amplification"] == pytest.approx(np.exp(ch["lyapunov_per_s"] * ch["horizon_s"]), rel=1e-6)
    assert main(["evaluate", "lee2009", "--chaos", "-1"]) == 2
    assert "--chaos must be in [0, 64]" in capsys.readouterr().err
