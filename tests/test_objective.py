"""The original's objective: COM advance per time, fall detection, the smooth surrogate."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax.control.controller import ControllerLayout, lee2009
from snakejax.control.gait import GaitConfig
from snakejax.model.state import stack_states
from snakejax.physics import algebra as al
from snakejax.physics.kinematics import forward_kinematics, point_positions
from snakejax.physics.params import Params
from snakejax.task.objective import ObjectiveConfig, horizon_steps, rollout, segment_roll_sin

F32 = jnp.float32
F64 = jnp.float64
DT = 2e-3
SHORT = ObjectiveConfig(gait=GaitConfig(march_time=0.4, max_pause=0.2), n_cycles=1)
OUTCOME_FIELDS = ("score", "surrogate", "speed", "body_lengths_per_s", "distance", "time", "max_roll")
FLAG_FIELDS = ("fell", "blew_up", "completed")


def _prm(system, state):
    return Params(system, len(state.batch_shape))


def roll_sin(system, state):
    """``segment_roll_sin`` of a state: (nb, *batch)."""
    return segment_roll_sin(_prm(system, state), forward_kinematics(system, state))


def tipped(system, state, angle=math.pi / 2):
    """``state`` rotated by ``angle`` about the world x axis (the worm's long axis), anchors reset."""
    half = angle / 2
    r = [math.cos(half), math.sin(half), 0.0, 0.0]
    s = eqx.tree_at(lambda x: x.quat, state, jnp.stack(al.quat_mul(r, al.rows(state.quat))).astype(system.dtype))
    anchor = jnp.stack(point_positions(_prm(system, s), forward_kinematics(system, s)))
    return eqx.tree_at(lambda x: x.anchor, s, anchor)


def test_config_and_horizon():
    cfg = ObjectiveConfig()
    assert cfg.n_cycles == 3 and cfg.roll_threshold == pytest.approx(math.radians(60))
    assert cfg.max_time == 15.0
    assert horizon_steps(cfg, 2e-3) == 7500 + 8
    assert horizon_steps(SHORT, 0.05) == 12 + 4
    for kwargs, word in [
        (dict(n_cycles=0), "n_cycles"),
        (dict(roll_threshold=2.0), "roll_threshold"),
        (dict(fall_penalty=-1.0), "fall_penalty"),
        (dict(gait="fast"), "gait"),
    ]:
        with pytest.raises(ValueError, match=word):
            ObjectiveConfig(**kwargs)
    with pytest.raises(ValueError, match="dt"):
        horizon_steps(cfg, 0.0)


def test_roll_measure_ignores_pitch_and_sees_rolls():
    system = sj.make_system(dtype=F32)
    straight = sj.initial_state(system)
    assert roll_sin(system, straight).shape == (10,)
    np.testing.assert_allclose(roll_sin(system, straight), 0.0, atol=1e-12)
    arched = sj.initial_state(system, q=jnp.full(9, -0.3, F32))  # bending pitches segments, no roll
    np.testing.assert_allclose(roll_sin(system, arched), 0.0, atol=1e-10)
    np.testing.assert_allclose(roll_sin(system, tipped(system, straight)), 1.0, atol=1e-6)
    np.testing.assert_allclose(roll_sin(system, tipped(system, straight, math.radians(30))), 0.5, atol=1e-6)
    on_slope = sj.make_system(terrain=sj.Plane(0.3), dtype=F32)
    np.testing.assert_allclose(roll_sin(on_slope, sj.initial_state(on_slope)), 0.0, atol=1e-10)
    # A batch (nb, B): each candidate its own roll.
    batch = stack_states([straight, tipped(system, straight), tipped(system, straight, math.radians(30))])
    got = roll_sin(system, batch)
    assert got.shape == (10, 3)
    np.testing.assert_allclose(got, np.broadcast_to([0.0, 1.0, 0.5], (10, 3)), atol=1e-6)


def test_fall_detection_and_scores():
    """Three short rollouts in one batch: lee2009 upright, lee2009 tipped on its side, and a
    zero-torque controller (weights 1/2)."""
    system = sj.make_system(dtype=F32)
    up = sj.initial_state(system)
    side = tipped(system, up)
    theta = jnp.asarray(lee2009(), F32)
    zero = jnp.asarray(np.append(np.full(27, 0.5), 0.7), F32)
    thetas = jnp.stack([theta, theta, zero])  # (B, P)
    states = stack_states([up, side, up])  # batch (3,), last
    n = horizon_steps(SHORT, DT)
    out = jax.jit(lambda th, s: rollout(system, th, DT, n, config=SHORT, state=s))(thetas, states)
    for f in OUTCOME_FIELDS + FLAG_FIELDS:
        assert getattr(out, f).shape == (3,), f
    assert not np.any(out.blew_up) and np.all(out.completed)
    # Upright lee2009: a real, non-zero speed; score = speed; no fall.
    assert not bool(out.fell[0]) and float(out.score[0]) == float(out.speed[0]) != 0.0
    np.testing.assert_allclose(out.speed[0], out.distance[0] / out.time[0], rtol=1e-6)
    np.testing.assert_allclose(out.body_lengths_per_s[0], out.speed[0] / 10.0, rtol=1e-6)
    assert SHORT.gait.march_time < float(out.time[0]) <= SHORT.max_time + 4 * DT
    np.testing.assert_allclose(out.surrogate[0], out.score[0], rtol=1e-3)
    # Tipped on its side: fell, scored 0 whatever it did; the surrogate is ~0 too.
    assert bool(out.fell[1]) and float(out.score[1]) == 0.0
    assert float(out.max_roll[1]) > math.radians(80)
    assert np.isfinite(out.speed[1])  # diagnostics still reported
    assert abs(float(out.surrogate[1])) < 1e-3
    # Zero torque: lies still.
    assert not bool(out.fell[2]) and abs(float(out.distance[2])) < 1e-3
    assert float(out.time[2]) < SHORT.max_time  # straight and still: the pause ends at once


@pytest.mark.slow  # ~23 s; test_engine.py checks a single candidate against the same one in a batch (float64)
def test_batch_rollout_equals_each_row_alone_f64():
    """``rollout`` on a (B, P) population scores every row as ``rollout`` on that row alone (P,)."""
    system = sj.make_system(terrain=sj.Plane(0.05), dtype=F64)
    rng = np.random.default_rng(4)
    rows = [lee2009()] + [np.append(rng.uniform(0, 1, 27), rng.uniform(0.3, 1.2)) for _ in range(3)]
    thetas = jnp.asarray(np.stack(rows))
    n = horizon_steps(SHORT, DT)
    run = jax.jit(lambda th: rollout(system, th, DT, n, config=SHORT))
    batch = run(thetas)
    assert batch.score.shape == (4,)
    assert np.all(np.asarray(batch.completed)) and not np.any(np.asarray(batch.blew_up))
    assert np.unique(np.asarray(batch.distance)).size == 4  # four different controllers
    for i in range(4):
        one = run(thetas[i])
        for f in OUTCOME_FIELDS:
            x = getattr(one, f)
            assert x.shape == (), f
            np.testing.assert_allclose(x, getattr(batch, f)[i], rtol=1e-9, atol=1e-12, err_msg=f"row {i} {f}")
        for f in FLAG_FIELDS:
            assert bool(getattr(one, f)) == bool(getattr(batch, f)[i]), f"row {i} {f}"


def test_layout_must_match_spec():
    system = sj.make_system(sj.WormSpec(n_muscles=2), dtype=F32)
    with pytest.raises(ValueError, match="muscles"):
        rollout(system, jnp.asarray(lee2009(), F32), DT, 10, layout=ControllerLayout(n_muscles=3))
