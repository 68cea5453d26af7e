"""Joints that turn and steering: the pitch-yaw worm, the heading objective, heading feedback,
and controller files across versions."""

import json
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax.control.files import load_controller, save_controller
from snakejax.physics.kinematics import Kinematics
from snakejax.physics.params import Params
from snakejax.physics.quantities import body_direction, heading_error


def test_pitch_yaw_spec_and_its_errors():
    spec = sj.WormSpec.pitch_yaw()
    axes = np.asarray(spec.joint_axes)
    np.testing.assert_array_equal(axes[0::2], [[0, 1, 0]] * 5)
    np.testing.assert_array_equal(axes[1::2], [[0, 0, 1]] * 4)
    mm = spec.muscle_matrix()
    assert spec.n_muscles == 5 and spec.yaw_muscles == (3, 4)
    assert np.all(mm[1::2, :3] == 0) and np.all(mm[0::2, 3:] == 0) and np.all(mm.sum(1) == 1)
    assert sj.WormSpec().yaw_muscles == ()
    mixed = tuple(tuple(1.0 if k == 0 else 0.0 for k in range(5)) for _ in range(9))
    with pytest.raises(ValueError, match="drives both pitch and yaw joints"):
        sj.WormSpec(joints="pitch-yaw", n_muscles=5, n_yaw_muscles=2, muscle_map=mixed)
    with pytest.raises(ValueError, match="n_yaw_muscles must be in"):
        sj.WormSpec(joints="pitch-yaw")
    with pytest.raises(ValueError, match="'zigzag': not a joint pattern"):
        sj.WormSpec(joints="zigzag")
    # yaw hinges at chosen joints: one yaw muscle each by default, the other joints pitch
    few = sj.WormSpec.yaw_at((1, 7))
    assert few.joints == "yaw-at:1,7" and few.n_muscles == 5 and few.yaw_muscles == (3, 4)
    axes = np.asarray(few.joint_axes)
    assert np.all(axes[[1, 7]] == (0, 0, 1)) and np.all(np.delete(axes, [1, 7], 0) == (0, 1, 0))
    mm = few.muscle_matrix()
    assert mm[1, 3] == mm[7, 4] == 1 and np.all(mm[[1, 7], :3] == 0) and np.all(np.delete(mm, [1, 7], 0)[:, 3:] == 0)
    for bad, msg in (("yaw-at:1,x", "must list joint indices"), ("yaw-at:7,1", "distinct, increasing"),
                     ("yaw-at:9", r"in \[0, 9\)"), ("yaw-at:" + ",".join(map(str, range(9))), "leaves no pitch")):
        with pytest.raises(ValueError, match=msg):
            sj.WormSpec(joints=bad, n_muscles=2, n_yaw_muscles=1)
    with pytest.raises(ValueError, match="disagree with joints"):
        sj.WormSpec(joints="pitch", joint_axes=((0, 0, 1),) * 9)


def _yawed_state(system, psi, batch=()):
    s = sj.initial_state(system, batch_shape=batch)
    q = jnp.asarray([math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)], s.quat.dtype)
    return sj.State(pos=s.pos, quat=jnp.broadcast_to(q.reshape((4,) + (1,) * len(batch)), s.quat.shape), vel=s.vel,
                    q=s.q, qd=s.qd, anchor=s.anchor, time=s.time)


def test_heading_of_a_turned_body_and_the_feedback_torque():
    spec = sj.WormSpec.pitch_yaw()
    system = sj.make_system(spec)
    state = _yawed_state(system, 0.3)
    kin = Kinematics(Params(system, 0), state)
    d = body_direction(kin)
    assert float(jnp.arctan2(d[1], d[0])) == pytest.approx(0.3, abs=1e-6)
    assert float(heading_error(d, 0.1)) == pytest.approx(0.2, abs=1e-6)
    assert float(heading_error(d, 0.3 + 2 * math.pi)) == pytest.approx(0.0, abs=1e-5)  # wrapped
    lay = sj.ControllerLayout(n_muscles=5, steer_muscles=spec.yaw_muscles)
    lo, hi = lay.bounds()
    assert lay.n_params == 5 * 9 + 1 + 2 and lay.names()[-2:] == ["gain[3]", "gain[4]"]
    assert lo[-1] == -hi[-1] == -lay.steer_gain_max and lay.period_index == 45
    theta = np.concatenate([np.full(45, 0.5), [0.7], [2.0, -20.0 / 80.0 / 0.2]])  # zero tent torque
    ctrl = lay.unflatten(jnp.asarray(theta, jnp.float32), heading=0.1)
    tau = np.asarray(ctrl.muscle_torques(0.0, kin))
    np.testing.assert_allclose(tau[:3], 0.0, atol=1e-5)
    np.testing.assert_allclose(tau[3:], [80.0 * 0.4, -20.0], rtol=1e-5)  # A·clip(g·e), e = 0.2
    ctrl_sat = lay.unflatten(jnp.asarray(np.r_[theta[:46], 5.0, -5.0], jnp.float32), heading=-1.0)
    np.testing.assert_allclose(np.asarray(ctrl_sat.muscle_torques(0.0, kin))[3:], [80.0, -80.0])  # saturated at A
    np.testing.assert_allclose(np.asarray(lay.flatten(ctrl)), theta, rtol=1e-6)


def test_heading_objective_rotates_distance_into_drift():
    from snakejax.control.gait import GaitConfig

    # One program structure for all three runs: no 0.5 or 1 in the gait, both headings off 0
    # (heading 0 measures along Terrain.uphill, another program), and a nonzero penalty each
    # time (penalty 0 drops the term), so only the kernel's constant tables differ.
    short = dict(gait=GaitConfig(march_time=0.8, max_pause=0.4), n_cycles=1)
    th = np.asarray(sj.lee2009())
    psi = 0.3
    a = sj.evaluate(th, config=sj.ObjectiveConfig(heading=psi, heading_penalty=0.2, **short))
    b = sj.evaluate(th, config=sj.ObjectiveConfig(heading=psi + math.pi / 2, heading_penalty=0.2, **short))
    # An open-loop controller moves the same way; only the measuring direction turns.
    assert float(b.distance) == pytest.approx(float(a.lateral_drift), abs=1e-5)
    assert float(b.lateral_drift) == pytest.approx(-float(a.distance), abs=1e-5)
    assert float(b.heading_error) == pytest.approx(float(a.heading_error) - math.pi / 2, abs=1e-5)
    assert float(a.heading_error) == pytest.approx(-psi, abs=1e-6)  # a pitch-only worm keeps heading 0
    assert 0.0 <= float(a.pause_bend) <= math.pi
    assert float(a.score) == pytest.approx(float(a.speed) - 0.2 * psi, abs=1e-6)  # it did not fall
    c = sj.evaluate(th, config=sj.ObjectiveConfig(heading=psi + math.pi / 2, heading_penalty=0.7, **short))
    assert float(c.score) == pytest.approx(float(b.score) - 0.5 * abs(float(b.heading_error)), abs=1e-6)
    with pytest.raises(ValueError, match="heading_penalty must be finite and >= 0"):
        sj.ObjectiveConfig(heading_penalty=-1.0)


def test_steered_pitch_yaw_rollout_scores_on_bumps_and_files_round_trip(tmp_path):
    from snakejax.control.gait import GaitConfig

    spec = sj.WormSpec.pitch_yaw()  # relief contact on the bumps, as by default
    lay = sj.ControllerLayout(n_muscles=5, steer_muscles=spec.yaw_muscles)
    theta = np.asarray(lay.sample(jax.random.PRNGKey(0), (3,)), float)
    # Numbers other than 0.5 and 1, so the kernel is this worm's build of the default objective
    # (0.8 and 0.4 are inputs of it, like 3 and 2), not a build of its own.
    cfg = sj.ObjectiveConfig(gait=GaitConfig(march_time=0.8, max_pause=0.4), n_cycles=1)
    terrain = sj.Bumps(height=0.05, seed=2)
    out = sj.evaluate(theta, spec=spec, layout=lay, config=cfg, terrain=terrain, terrains=2)
    assert np.shape(out.score) == (3, 2) and np.all(np.isfinite(np.asarray(out.heading_error)) | np.asarray(out.blew_up))
    one = sj.evaluate(theta[1], spec=spec, layout=lay, config=cfg, terrain=sj.Bumps(height=0.05, seed=3))
    assert float(one.distance) == float(np.asarray(out.distance)[1, 1])  # lane and chunk independent
    path = tmp_path / "steer.json"
    save_controller(path, theta[0], lay, spec, name="steer")
    d = json.loads(path.read_text())
    assert d["version"] == 5 and d["family"] == "tents" and d["steer_muscles"] == [3, 4]
    saved = load_controller(path)
    assert saved.layout == lay and saved.spec == spec and saved.period == pytest.approx(theta[0, 45])
    np.testing.assert_array_equal(saved.params, theta[0])


def test_version_1_controller_files_still_load_and_score_exactly_as_before(tmp_path):
    from snakejax.control.gait import GaitConfig

    # A version-1 file: a permeable-body gait, kept as data (docs/data/permeable_gaits/).
    path_v1 = pathlib.Path(__file__).resolve().parents[1] / "docs/data/permeable_gaits/default_seed0.json"
    v1 = json.loads(path_v1.read_text())
    assert v1["version"] == 1 and "steer_muscles" not in v1
    saved = load_controller(path_v1)
    assert saved.layout == sj.ControllerLayout() and saved.spec == sj.WormSpec(relief_contact=False)  # no such field in the file
    np.testing.assert_array_equal(saved.params, v1["params"])
    path = tmp_path / "v2.json"
    save_controller(path, saved.params, saved.layout, saved.spec)
    again = load_controller(path)
    cfg = sj.ObjectiveConfig(gait=GaitConfig(march_time=0.8, max_pause=0.4), n_cycles=1)  # the default's build
    a = sj.evaluate(saved.params, spec=saved.spec, layout=saved.layout, config=cfg)
    b = sj.evaluate(again.params, spec=again.spec, layout=again.layout, config=cfg)
    assert float(a.score) == float(b.score) and float(a.distance) == float(b.distance)
    bad = dict(v1, steer_muscles=[0])
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="steering fields need version 2"):
        load_controller(tmp_path / "bad.json")
