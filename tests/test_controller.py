"""Tent basis, the flat parameter layout, its bounds and reparametrisation, and controller files."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax.control.controller import (
    AMPLITUDE,
    LEE2009_PERIOD,
    LEE2009_WEIGHTS,
    PERIOD_MAX,
    PERIOD_MIN,
    PERIOD_UNIT,
    ControllerLayout,
    TentController,
    lee2009,
    tent_basis,
)
from snakejax.control.files import controller_from_dict, controller_to_dict, load_controller, resolve_controller

F64 = jnp.float64


@pytest.mark.parametrize("n", [1, 2, 5, 9])
def test_tent_basis_partition_of_unity_and_shape(n):
    s = jnp.linspace(-2.0, 3.0, 1001, dtype=F64)
    B = jax.vmap(lambda p: tent_basis(p, n))(s)
    assert B.shape == (1001, n)
    np.testing.assert_allclose(B.sum(1), 1.0, atol=1e-12)
    assert float(B.min()) >= 0.0 and float(B.max()) <= 1.0
    assert int(jnp.max(jnp.sum(B > 1e-12, axis=1))) <= 2  # at most two tents overlap


def test_tent_basis_periodic_and_interpolates_nodes():
    n = 9
    s = jnp.linspace(0.0, 1.0, 37, dtype=F64)
    base = jax.vmap(lambda p: tent_basis(p, n))(s)
    for k in (-3, 1, 7):
        np.testing.assert_allclose(jax.vmap(lambda p: tent_basis(p, n))(s + k), base, atol=1e-12)
    # At node j the basis is the unit vector e_j ...
    nodes = jnp.arange(n, dtype=F64) / n
    np.testing.assert_allclose(jax.vmap(lambda p: tent_basis(p, n))(nodes), np.eye(n), atol=1e-12)
    # ... halfway between nodes j and j+1 (periodically) it is 1/2, 1/2 ...
    mid = jax.vmap(lambda p: tent_basis(p, n))(nodes + 0.5 / n)
    expect = 0.5 * (np.eye(n) + np.roll(np.eye(n), 1, axis=1))
    np.testing.assert_allclose(mid, expect, atol=1e-12)
    # ... and values @ basis is the periodic linear interpolation of the node values.
    vals = jnp.asarray(np.random.default_rng(0).normal(size=n))
    s = jnp.linspace(0.0, 1.0, 200, endpoint=False, dtype=F64)
    interp = jax.vmap(lambda p: vals @ tent_basis(p, n))(s)
    ref = np.interp(np.asarray(s), np.arange(n + 1) / n, np.append(np.asarray(vals), vals[0]))
    np.testing.assert_allclose(interp, ref, atol=1e-12)
    with pytest.raises(ValueError, match="n_nodes"):
        tent_basis(0.1, 0)


def test_controller_torques_at_nodes_offset_and_period():
    layout = ControllerLayout()
    theta = jnp.asarray(lee2009(), F64)
    ctrl = layout.unflatten(theta)
    T = float(ctrl.period)
    w = np.asarray(LEE2009_WEIGHTS)
    for j in range(layout.n_nodes):
        t = j * T / layout.n_nodes
        # The weight w is stored in [0, 1]; the torque uses w - 1/2, so it lies in [-A/2, A/2].
        np.testing.assert_allclose(ctrl.muscle_torques(t), AMPLITUDE * (w[:, j] - 0.5), atol=1e-9)
        np.testing.assert_allclose(ctrl.muscle_torques(t + 3 * T), ctrl.muscle_torques(t), atol=1e-9)
    mm = jnp.asarray(sj.WormSpec().muscle_matrix())
    tau = ctrl.joint_torques(mm, 0.3)
    np.testing.assert_allclose(tau, np.repeat(np.asarray(ctrl.muscle_torques(0.3)), 3), atol=1e-12)
    ts = jnp.linspace(0.0, 5.0, 301, dtype=F64)
    assert float(jnp.max(jnp.abs(jax.vmap(ctrl.muscle_torques)(ts)))) <= AMPLITUDE / 2 + 1e-9


def test_layout_counts_bounds_and_round_trips():
    layout = ControllerLayout()
    assert layout.n_params == 28 and layout.n_weights == 27
    assert len(layout.names()) == 28 and layout.names()[-1] == "period"
    lo, hi = layout.bounds()
    np.testing.assert_array_equal(lo[:27], 0.0)
    np.testing.assert_array_equal(hi[:27], 1.0)
    assert (lo[-1], hi[-1]) == (PERIOD_MIN, PERIOD_MAX) == (0.25, 1.25)
    assert PERIOD_MIN == 50 * PERIOD_UNIT and PERIOD_MAX == 250 * PERIOD_UNIT
    assert ControllerLayout(n_muscles=2, n_nodes=5).n_params == 11

    theta = jnp.asarray(lee2009(), F64)
    ctrl = layout.unflatten(theta)
    assert isinstance(ctrl, TentController) and ctrl.weights.shape == (3, 9)
    np.testing.assert_array_equal(ctrl.weights, np.asarray(LEE2009_WEIGHTS))
    assert float(ctrl.period) == LEE2009_PERIOD
    np.testing.assert_array_equal(layout.flatten(ctrl), theta)

    key = jax.random.PRNGKey(3)
    samples = layout.sample(key, (64,), dtype=F64)
    assert samples.shape == (64, 28)
    assert np.all(samples >= lo) and np.all(samples <= hi)
    np.testing.assert_array_equal(samples, layout.sample(key, (64,), dtype=F64))  # reproducible
    layout.validate(samples)  # valid

    # Unconstrained form: any real vector maps to a valid controller, and it inverts.
    z = jnp.concatenate([jnp.full((1, 28), -1e3), jnp.full((1, 28), 1e3), jax.random.normal(key, (6, 28))]).astype(F64)
    th = layout.from_unconstrained(z)
    assert np.all(np.isfinite(th)) and np.all(th >= lo) and np.all(th <= hi)
    layout.validate(th)
    np.testing.assert_allclose(layout.from_unconstrained(layout.to_unconstrained(samples)), samples, atol=1e-9)
    zt = layout.to_unconstrained(theta)  # lee2009 has a weight of exactly 0: still finite
    assert np.all(np.isfinite(zt))
    np.testing.assert_allclose(layout.from_unconstrained(zt), theta, atol=2e-6)
    np.testing.assert_array_equal(layout.project(theta.at[0].set(2.0).at[-1].set(0.0))[jnp.array([0, 27])], [1.0, 0.25])


def test_validate_errors_name_the_problem():
    layout = ControllerLayout()
    good = lee2009()
    with pytest.raises(ValueError, match=r"shape \(28,\)"):
        layout.validate(good[:-1])
    with pytest.raises(ValueError, match=r"w\[0,3\].*not finite"):
        layout.validate(np.where(np.arange(28) == 3, np.nan, good))
    with pytest.raises(ValueError, match=r"w\[1,0\].*outside its bounds \[0, 1\]"):
        layout.validate(np.where(np.arange(28) == 9, 1.5, good))
    with pytest.raises(ValueError, match="period.*outside its bounds.*seconds"):
        layout.validate(np.append(good[:-1], 147.3))  # the original's step units, not seconds
    with pytest.raises(ValueError, match=r"candidate 2"):
        layout.validate(np.stack([good, good, np.append(good[:-1], 0.1)]))
    for kwargs, word in [
        (dict(n_nodes=0), "n_nodes"),
        (dict(n_muscles=1.5), "n_muscles"),
        (dict(period_min=2.0, period_max=1.0), "period"),
        (dict(amplitude=-1.0), "amplitude"),
    ]:
        with pytest.raises(ValueError, match=word):
            ControllerLayout(**kwargs)


def test_lee2009_preset():
    theta = lee2009()
    assert theta.shape == (28,)
    ControllerLayout().validate(theta)
    assert theta[-1] == pytest.approx(0.736576)
    assert theta[-1] / PERIOD_UNIT == pytest.approx(147.3152)  # inside the original's [50, 250]
    assert theta[11] == 0.0 and theta[0] == 0.419852 and theta[26] == 0.672078
    assert resolve_controller("lee2009").name == "lee2009"


def test_controller_file_round_trip_and_errors(tmp_path):
    spec = sj.WormSpec(n_segments=7, n_muscles=2, joint_damping=0.1)
    layout = ControllerLayout(n_muscles=2, n_nodes=4)
    theta = np.asarray(layout.sample(jax.random.PRNGKey(0), dtype=F64))
    path = tmp_path / "c.json"
    sj.save_controller(path, theta, layout, spec, name="mine")
    saved = load_controller(path)
    np.testing.assert_array_equal(saved.params, theta)
    assert saved.layout == layout and saved.spec == spec and saved.name == "mine"
    assert saved.period == theta[-1]
    assert resolve_controller(str(path)).spec == spec
    d = json.loads(path.read_text())
    assert d["n_nodes"] == 4 and d["period"] == theta[-1] and len(d["params"]) == 9

    with pytest.raises(FileNotFoundError, match="not found"):
        load_controller(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="unknown controller"):
        resolve_controller("lee2010")
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "snakejax.controller", "params": [0.1, ')
    with pytest.raises(ValueError, match="not valid JSON"):
        load_controller(bad)
    good = controller_to_dict(lee2009(), name="x")
    assert controller_from_dict(good).name == "x"
    cases = [
        (dict(format="other"), "not a snakejax controller"),
        (dict(version=7), "version"),
        (dict(params=good["params"][:-1]), "has 27 numbers, expected"),
        (dict(params=good["params"][:-1] + ["0.7"]), "only numbers"),
        (dict(period=0.5), "disagrees"),
        (dict(params=[2.0] + good["params"][1:]), "outside its bounds"),
        (dict(n_nodes=0), "n_nodes"),
        (dict(n_muscles=2), "spec has 3 muscles"),
        (dict(spec={"n_segments": 1}), "n_segments"),
        (dict(spec={"wings": 2}), "unknown fields"),
    ]
    for change, word in cases:
        with pytest.raises(ValueError, match=word):
            controller_from_dict({**good, **change})
    with pytest.raises(ValueError, match="JSON object"):
        controller_from_dict([1, 2])


def test_batch_last_controllers_equal_one_at_a_time():
    """``tent_basis`` puts the node axis first; ``unflatten`` of a (B, P) batch gives weights
    (nm, N, B), and a batch of controllers produces every candidate's own torques."""
    n = 9
    s = jnp.linspace(-1.3, 2.7, 11)
    np.testing.assert_array_equal(tent_basis(s, n), jax.vmap(lambda p: tent_basis(p, n))(s).T)
    layout = ControllerLayout()
    thetas = np.asarray(layout.sample(jax.random.PRNGKey(0), (4,), dtype=jnp.float32))
    ctrl = layout.unflatten(thetas)
    assert ctrl.weights.shape == (3, n, 4) and ctrl.period.shape == (4,)
    np.testing.assert_array_equal(layout.flatten(ctrl), thetas)
    t = jnp.asarray([0.0, 0.1, 0.37, 1.9], jnp.float32)
    mm = np.asarray(sj.make_system().muscle_map)
    batch = ctrl.joint_torques(mm, t)
    assert batch.shape == (9, 4)
    for i in range(4):
        one = layout.unflatten(thetas[i])
        np.testing.assert_allclose(batch[:, i], one.joint_torques(mm, t[i]), rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(one.joint_torques(mm, t[i]), mm @ one.muscle_torques(t[i]), rtol=1e-6, atol=1e-5)


def test_wave_family_plays_one_profile_with_a_lag_per_muscle(tmp_path):
    """The travelling-wave layout: N shared weights, T, λ; muscle k's torque is muscle 0's
    delayed by k·λ periods; flat ↔ structured round trip; files (version 4) round trip; a
    version-2 file naming a family is refused."""
    lay = ControllerLayout(n_muscles=9, n_nodes=5, wave=True)
    assert lay.n_params == 5 + 2 and lay.family == "wave" and lay.names()[-2:] == ["period", "lag"]
    lo, hi = lay.bounds()
    np.testing.assert_array_equal(lo[-1:], [0.0]) and np.testing.assert_array_equal(hi[-1:], [1.0])
    theta = np.array([0.1, 0.9, 0.4, 0.7, 0.2, 0.6, 0.13])
    ctrl = lay.unflatten(jnp.asarray(theta))
    np.testing.assert_allclose(lay.flatten(ctrl), theta, rtol=1e-6)
    T, lag = theta[-2], theta[-1]
    t = np.linspace(0.0, 2.0, 37)
    tau = np.asarray(jax.vmap(ctrl.muscle_torques)(jnp.asarray(t)))  # (37, 9)
    for k in range(9):
        delayed = np.asarray(jax.vmap(ctrl.muscle_torques)(jnp.asarray(t - k * lag * T)))[:, 0]
        np.testing.assert_allclose(tau[:, k], delayed, atol=1e-4)
    assert not np.allclose(tau[:, 0], tau[:, 1])
    with pytest.raises(ValueError, match="wave of 5 nodes"):
        lay.validate(np.zeros(8))
    spec = sj.WormSpec(n_muscles=9)
    d = controller_to_dict(theta, lay, spec, name="w")
    assert d["version"] == 5 and d["family"] == "wave" and d["silent_muscles"] == []
    back = controller_from_dict(json.loads(json.dumps(d)))
    assert back.layout == lay and np.array_equal(back.params, theta)
    with pytest.raises(ValueError, match="needs version 3"):
        controller_from_dict({**d, "version": 2})
    with pytest.raises(ValueError, match="'family' must be one of"):
        controller_from_dict({**d, "family": "spline"})


def test_silent_muscles_play_no_wave_and_keep_their_steering():
    """A wave's silent muscles (the pitch-wave family's yaw muscles) have zero open-loop torque,
    the others play the profile exactly as without silent muscles, a silent steering muscle
    still adds its feedback; version-4 files carry them, a version-3 file naming them is
    refused, and tents layouts or all-silent waves are refused."""
    spec = sj.WormSpec.pitch_yaw(5, 4)
    plain = ControllerLayout(n_muscles=9, n_nodes=5, wave=True, steer_muscles=spec.yaw_muscles)
    lay = ControllerLayout(n_muscles=9, n_nodes=5, wave=True, steer_muscles=spec.yaw_muscles,
                           silent_muscles=spec.yaw_muscles)
    assert lay.n_params == plain.n_params == 5 + 2 + 4
    theta = np.array([0.1, 0.9, 0.4, 0.7, 0.2, 0.6, 0.13, 2.0, -1.0, 0.5, 3.0])
    t = jnp.linspace(0.0, 2.0, 23)
    tau = np.asarray(jax.vmap(lay.unflatten(jnp.asarray(theta)).muscle_torques)(t))
    ref = np.asarray(jax.vmap(plain.unflatten(jnp.asarray(theta)).muscle_torques)(t))
    silent = list(spec.yaw_muscles)
    playing = [k for k in range(9) if k not in silent]
    np.testing.assert_array_equal(tau[:, silent], 0.0)
    np.testing.assert_array_equal(tau[:, playing], ref[:, playing])
    assert np.abs(ref[:, silent]).max() > 1.0
    d = controller_to_dict(theta, lay, spec, name="pw")
    assert d["version"] == 5 and d["silent_muscles"] == silent
    back = controller_from_dict(json.loads(json.dumps(d)))
    assert back.layout == lay and np.array_equal(back.params, theta)
    with pytest.raises(ValueError, match="'silent_muscles' field needs version 4"):
        controller_from_dict({**d, "version": 3})
    with pytest.raises(ValueError, match="silent_muscles is for the wave family"):
        ControllerLayout(n_muscles=9, silent_muscles=(1,))
    with pytest.raises(ValueError, match="leaves no muscle"):
        ControllerLayout(n_muscles=2, wave=True, silent_muscles=(0, 1))
    with pytest.raises(ValueError, match="distinct muscle indices"):
        ControllerLayout(n_muscles=3, wave=True, silent_muscles=(4,))


@pytest.mark.slow  # ~1.5 min: two float64 kernel builds and two JAX compiles
def test_wave_and_per_joint_families_score_alike_on_both_engines():
    """Both engines run the new families (the kernel lowers them from the same rollout)."""
    cfg = sj.ObjectiveConfig(gait=sj.GaitConfig(march_time=0.4, max_pause=0.2), n_cycles=1)
    spec = sj.WormSpec(n_muscles=9)
    rng = np.random.default_rng(0)
    for lay in (ControllerLayout(n_muscles=9, wave=True), ControllerLayout(n_muscles=9)):
        lo, hi = lay.bounds()
        theta = lo + (hi - lo) * rng.uniform(size=(3, lay.n_params))
        a, b = (sj.evaluate(theta, spec=spec, layout=lay, config=cfg, dtype="float64", engine=e)
                for e in ("jax", "auto"))
        np.testing.assert_allclose(np.asarray(a.score), np.asarray(b.score), rtol=1e-9, atol=1e-12)
        assert np.asarray(a.valid).all()


def test_files_record_their_physics_and_task_and_name_what_differs(tmp_path):
    """A version-5 file keeps the physics and task records it was saved with; another setting's
    differences come back as short phrases (what ``snakejax evaluate`` prints on one line); a
    version-4 file (no records) loads and compares to nothing; a record of the wrong type or in an
    older version is refused."""
    import json

    from snakejax.control.files import physics_changes, physics_record, task_record

    spec = sj.WormSpec.solid()
    made = physics_record(spec, sj.ContactParams(), 1e-3)
    task = task_record("slope", 0.2, 0.0, 3.0, 2.0, 3)
    path = tmp_path / "g.json"
    sj.save_controller(path, sj.lee2009(), spec=spec, name="g", physics=made, task=task)
    saved = sj.load_controller(path)
    assert saved.physics == made and saved.task == task and made["body"] == "solid"
    assert len(made["fingerprint"]) == 12
    assert physics_changes(saved, made, task) == []
    other = physics_record(spec.with_body("permeable"), sj.ContactParams(stiffness=1e4), 5e-4)
    assert other["fingerprint"] != made["fingerprint"]
    changes = physics_changes(saved, other, task_record("flat", 0.0, 0.0, 3.0, 2.0, 3))
    for phrase in ("body solid -> permeable", "self-collision True -> False", "dt 0.001 -> 0.0005",
                   "contact stiffness 5000 -> 10000", "terrain slope -> flat", "slope 0.2 -> 0"):
        assert phrase in changes, changes
    d = json.loads(path.read_text())
    old = {k: v for k, v in d.items() if k not in ("physics", "task")} | {"version": 4}
    assert physics_changes(sj.control.files.controller_from_dict(old), other, task) == []
    with pytest.raises(ValueError, match="'physics' field needs version 5"):
        sj.control.files.controller_from_dict({**old, "physics": made})
    with pytest.raises(ValueError, match="'task' must be a JSON object"):
        sj.control.files.controller_from_dict({**d, "task": [1]})
