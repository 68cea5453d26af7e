"""Independent reference: snakejax's floating-chain dynamics against MuJoCo, in free flight.

The same worm is written as an MJCF model inside this file: a free joint on segment 0, one
hinge per joint, box geoms of mass ``spec.mass`` (a solid cube of side a has inertia
m a²/6 about every centre axis, exactly snakejax's), the spec's ``joint_damping`` on every
hinge, no joint limits, no ground, contacts disabled, integrator RK4, the same dt.  Both are
driven by the same per-step torque array (zero-order hold) from a random initial joint rate
and a non-zero base twist, with gravity on, in float64, over 2 s.

MuJoCo conventions used (read from MuJoCo's ``engine_core_smooth.c``: ``mj_kinematics`` and
``mj_comPos``; and checked numerically by ``test_mujoco_conventions`` below):

* free joint ``qpos = [x, y, z, qw, qx, qy, qz]``: world position of the body frame origin
  (here the segment's centre of mass) and the body→world quaternion, scalar first;
* free joint ``qvel = [v, ω]``: the translational dofs are the global x, y, z axes (world-frame
  linear velocity of the body origin), the rotational dofs are the body's own axes
  (``xmat`` columns: body-frame angular velocity);
* hinge: the child rotates by ``quat ⊗ axisAngle(axis, qpos)`` about ``axis`` given in the
  child body frame through the anchor ``pos`` (child frame): right-handed, positive angle;
* ``<motor gear="1">``: generalized force = ctrl; RK4 holds ctrl over the four stages and
  treats joint damping explicitly (only the Euler/implicit integrators treat it implicitly).

So ``State.vel = [ω_body; v_body]`` maps to ``qvel[0:3] = R0 v_body``, ``qvel[3:6] = ω_body``.
"""

from __future__ import annotations

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax.model.mjcf import worm_mjcf

mujoco = pytest.importorskip("mujoco")

jax.config.update("jax_enable_x64", True)

DT = 1e-3
T_END = 2.0
N_STEPS = int(round(T_END / DT))
STRIDE = 10
TOL = 1e-3
CLEARANCE = 100.0  # free flight: 2 s of fall from here never reaches the ground plane
VEL0 = np.array([0.3, -0.5, 0.4, 1.0, 0.5, 2.0])  # [ω; v] in the base frame

# Alternating +y / +z hinges, the last one oblique (WormSpec normalises it).
CUSTOM_AXES = tuple((0.0, 1.0, 0.0) if j % 2 == 0 else (0.0, 0.0, 1.0) for j in range(8))
CUSTOM_AXES += ((0.3, 0.8, -0.5),)

SPECS = {
    "default": sj.WormSpec(),
    "six_segments": sj.WormSpec(n_segments=6, n_muscles=2),
    "custom_axes": sj.WormSpec(joint_axes=CUSTOM_AXES, hinge_height=0.25),
    # The named pitch-yaw pattern (alternating +y / +z hinges, 3 pitch + 2 yaw muscles).
    "pitch_yaw": sj.WormSpec.pitch_yaw(),
    # Yaw hinges at chosen joints (1 and 7), pitch elsewhere.
    "yaw_at": sj.WormSpec.yaw_at((1, 7)),
}


# --------------------------------------------------------------------------- rotations (numpy)
# Written out here rather than taken from snakejax, so the comparison shares no code with it.


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z), or a stack of them (..., 4) -> (..., 3, 3)."""
    w, x, y, z = np.moveaxis(np.asarray(q, float), -1, 0)
    R = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.moveaxis(np.asarray(R), (0, 1), (-2, -1))


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product a ⊗ b."""
    aw, av, bw, bv = a[0], np.asarray(a[1:]), b[0], np.asarray(b[1:])
    return np.r_[aw * bw - av @ bv, aw * bv + bw * av + np.cross(av, bv)]


def quat_exp(phi) -> np.ndarray:
    """Unit quaternion of the rotation vector phi (rad)."""
    phi = np.asarray(phi, float)
    th = np.linalg.norm(phi)
    if th < 1e-12:
        return np.r_[1.0, 0.5 * phi]
    return np.r_[np.cos(th / 2), np.sin(th / 2) * phi / th]


def axis_angle_matrix(axis, angle) -> np.ndarray:
    """Rodrigues: the active right-handed rotation by ``angle`` about the unit ``axis``."""
    u = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_rotation_helpers():
    """The helpers above agree with each other (so a wrong helper cannot hide a mismatch)."""
    u = np.array([0.3, 0.8, -0.5])
    u /= np.linalg.norm(u)
    q = quat_exp(0.7 * u)
    np.testing.assert_allclose(quat_to_matrix(q), axis_angle_matrix(u, 0.7), atol=1e-14)
    p = random_quat(3)
    np.testing.assert_allclose(quat_to_matrix(quat_mul(p, q)), quat_to_matrix(p) @ quat_to_matrix(q), atol=1e-14)
    np.testing.assert_allclose(quat_to_matrix(np.stack([p, q]))[1], quat_to_matrix(q), atol=0)
    np.testing.assert_allclose(quat_to_matrix(p) @ quat_to_matrix(p).T, np.eye(3), atol=1e-14)


# --------------------------------------------------------------------------- MuJoCo model


def run_mujoco(spec, state0, torques, dt, stride):
    """Step MuJoCo under the per-step torques; sample every ``stride`` steps."""
    model = mujoco.MjModel.from_xml_string(worm_mjcf(spec, dt))
    a, m = spec.side, spec.mass
    # The compiled model has exactly snakejax's masses, inertias and inertial frames.
    np.testing.assert_allclose(model.body_mass[1:], m, rtol=1e-12)
    np.testing.assert_allclose(model.body_inertia[1:], m * a * a / 6.0, rtol=1e-12)
    np.testing.assert_allclose(model.body_ipos[1:], 0.0, atol=1e-12)
    assert model.nq == 7 + spec.n_joints and model.nv == 6 + spec.n_joints and model.nu == spec.n_joints

    data = mujoco.MjData(model)
    R0 = quat_to_matrix(np.asarray(state0.quat))
    vel = np.asarray(state0.vel)
    data.qpos[:3] = np.asarray(state0.pos)
    data.qpos[3:7] = np.asarray(state0.quat)
    data.qpos[7:] = np.asarray(state0.q)
    data.qvel[:3] = R0 @ vel[3:]  # world-frame linear velocity of the base COM
    data.qvel[3:6] = vel[:3]  # body-frame angular velocity
    data.qvel[6:] = np.asarray(state0.qd)
    out = {k: [] for k in ("time", "pos", "quat", "R", "q", "qd", "v_world", "w_body")}
    for k in range(torques.shape[0]):
        data.ctrl[:] = torques[k]
        mujoco.mj_step(model, data)
        if (k + 1) % stride == 0:
            out["time"].append(data.time)
            out["pos"].append(data.qpos[:3].copy())
            out["quat"].append(data.qpos[3:7].copy())
            R = np.zeros(9)
            mujoco.mju_quat2Mat(R, data.qpos[3:7])  # (data.xmat is from the last RK4 stage)
            out["R"].append(R.reshape(3, 3))
            out["q"].append(data.qpos[7:].copy())
            out["qd"].append(data.qvel[6:].copy())
            out["v_world"].append(data.qvel[:3].copy())
            out["w_body"].append(data.qvel[3:6].copy())
    return {k: np.asarray(v) for k, v in out.items()}


# --------------------------------------------------------------------------- snakejax side


def torque_program(n_joints: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Two sinusoids per joint (amplitudes 5 and 3, 3–6 Hz, random phases), ramped in over
    0.25 s so the start-up impulse does not spin the light end segments up to the ±90° limit;
    plus random initial joint rates."""
    rng = np.random.default_rng(seed)
    t = np.arange(N_STEPS) * DT
    env = np.where(t < 0.25, np.sin(np.pi * t / 0.5) ** 2, 1.0)[:, None]
    tau = np.zeros((N_STEPS, n_joints))
    for amp in (5.0, 3.0):
        phase = rng.uniform(0.0, 2 * np.pi, n_joints)
        freq = rng.uniform(3.0, 6.0, n_joints)
        tau += amp * np.sin(2 * np.pi * freq[None] * t[:, None] + phase[None])
    return env * tau, rng.normal(0.0, 0.2, n_joints)


def random_quat(seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=4)
    return q / np.linalg.norm(q)


def run_snakejax(system, state0, torques):
    # The system is closed over, not passed: its constants then fold at trace time (the
    # engine's zero and one entries vanish), which makes the RK4 program about twice as fast
    # to compile and ten times as fast to run as with the model's leaves traced.
    fn = jax.jit(lambda st, tau: sj.simulate(system, st, tau, DT, N_STEPS, stride=STRIDE, method="rk4"))
    # The unrolled RK4 × articulated-body graph is large; XLA's backend optimisation only
    # slows its compilation down here (run time is a couple of seconds either way).
    compiled = fn.lower(state0, torques).compile(compiler_options={"xla_backend_optimization_level": 0})
    return compiled(state0, torques)


def _setup(name: str, seed: int):
    spec = SPECS[name]
    system = sj.make_system(spec, dtype=jnp.float64)
    tau, qd0 = torque_program(spec.n_joints, seed)
    state0 = sj.initial_state(system, clearance=CLEARANCE, qd=qd0, vel=VEL0)
    if name == "custom_axes":  # a tilted start exercises every frame conversion
        state0 = eqx.tree_at(lambda s: s.quat, state0, jnp.asarray(random_quat(seed), jnp.float64))
    return spec, system, state0, tau


@pytest.mark.parametrize("name,seed", [
    # One case in the default suite: yaw_at, the original 10-segment worm with hinges 1 and 7
    # turned to yaw, runs every code path of the original worm's pitch hinges and the yaw axis
    # as well.  The original worm itself (default), six segments, custom_axes (oblique hinge,
    # tilted start) and pitch_yaw (alternating) run with -m slow.
    pytest.param("default", 0, marks=pytest.mark.slow), pytest.param("six_segments", 1, marks=pytest.mark.slow),
    pytest.param("custom_axes", 2, marks=pytest.mark.slow), pytest.param("pitch_yaw", 3, marks=pytest.mark.slow),
    ("yaw_at", 6),
])
def test_matches_mujoco_in_free_flight(name, seed):
    spec, system, state0, tau = _setup(name, seed)
    t0 = time.perf_counter()
    traj = run_snakejax(system, state0, jnp.asarray(tau))
    jax.block_until_ready(traj)
    t_sj = time.perf_counter() - t0
    ref = run_mujoco(spec, state0, tau, DT, STRIDE)

    s = traj.states  # one worm, batch (): recorded leaves (T, ...)
    assert s.pos.shape == (N_STEPS // STRIDE, 3) and s.q.shape == (N_STEPS // STRIDE, spec.n_joints)
    assert not bool(traj.blew_up)
    assert float(traj.max_depth) == 0.0, "the worm touched the ground: not free flight"
    # The penalty joint limit (snakejax only) must never engage: stay well inside it.
    q_sj = np.asarray(s.q)
    assert np.abs(q_sj).max() < spec.joint_limit - 0.2
    assert np.abs(ref["q"]).max() < spec.joint_limit - 0.2
    # Same sample times.
    np.testing.assert_allclose(np.asarray(s.time), ref["time"], atol=1e-9)

    quat = np.asarray(s.quat)
    R_sj = quat_to_matrix(quat)  # (T, 3, 3)
    R_w = np.einsum("tij,tj->ti", R_sj, np.asarray(s.vel)[:, 3:])
    errs = {
        "pos": np.abs(np.asarray(s.pos) - ref["pos"]).max(),
        "quat (up to sign)": np.minimum(np.abs(quat - ref["quat"]).max(1), np.abs(quat + ref["quat"]).max(1)).max(),
        "rotation matrix": np.abs(R_sj - ref["R"]).max(),
        "joint angles": np.abs(q_sj - ref["q"]).max(),
        "joint rates": np.abs(np.asarray(s.qd) - ref["qd"]).max(),
        "base world velocity": np.abs(R_w - ref["v_world"]).max(),
        "base body angular velocity": np.abs(np.asarray(s.vel)[:, :3] - ref["w_body"]).max(),
    }
    print(f"\n[{name}] snakejax {t_sj:.1f} s; max |snakejax - MuJoCo| over {len(ref['time'])} samples:")
    for k, v in errs.items():
        print(f"  {k:28s} {v:.3e}")
    # The motion is far from trivial (the comparison would be vacuous otherwise).
    assert np.abs(ref["q"]).max() > 0.3
    assert np.linalg.norm(ref["pos"][-1] - ref["pos"][0]) > 1.0
    bad = {k: v for k, v in errs.items() if not v < TOL}
    assert not bad, f"snakejax and MuJoCo disagree beyond {TOL}: {bad}"


def test_mujoco_conventions():
    """The frame and sign conventions the comparison relies on, checked on MuJoCo itself."""
    # Free joint: integrate a tilted box's qpos with a given qvel over a tiny h.
    xml = '<mujoco><worldbody><body><freejoint/><geom type="box" size=".5 .5 .5" mass="1"/></body></worldbody></mujoco>'
    model = mujoco.MjModel.from_xml_string(xml)
    quat = random_quat(7)
    v, w = np.array([0.3, -1.0, 0.7]), np.array([0.9, 0.2, -0.4])
    qpos = np.r_[1.0, 2.0, 3.0, quat]
    h = 1e-6
    mujoco.mj_integratePos(model, qpos, np.r_[v, w], h)
    np.testing.assert_allclose((qpos[:3] - [1.0, 2.0, 3.0]) / h, v, rtol=1e-9)  # world-frame linear
    expected = quat_mul(quat, quat_exp(h * w))
    np.testing.assert_allclose(qpos[3:], expected, atol=1e-12)  # body-frame angular: q ⊗ exp(hω)

    # Hinge about +y, positive angle: the child pitches nose-down (its +x axis gains −z), as in
    # snakejax's convention, and the child rotates about the hinge point.
    xml = (
        '<mujoco><worldbody><body><geom type="box" size=".5 .5 .5" mass="1"/>'
        '<body pos="1 0 0"><joint type="hinge" pos="-.5 0 .2" axis="0 1 0"/>'
        '<geom type="box" size=".5 .5 .5" mass="1"/></body></body></worldbody></mujoco>'
    )
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    data.qpos[0] = 0.3
    mujoco.mj_kinematics(model, data)
    R = data.xmat[2].reshape(3, 3)
    E = axis_angle_matrix([0.0, 1.0, 0.0], 0.3)
    np.testing.assert_allclose(R, E, atol=1e-12)
    assert R[2, 0] < 0
    rp, rc = np.array([0.5, 0.0, 0.2]), np.array([-0.5, 0.0, 0.2])
    np.testing.assert_allclose(data.xpos[2], rp - E @ rc, atol=1e-12)
