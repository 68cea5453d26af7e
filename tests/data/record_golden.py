"""Record golden trajectories from the engine as it stands (run once; see README.md here).

Every scenario runs the reference engine (``snakejax.simulate`` under ``vmap``) in float64 and
stores its inputs and outputs in ``golden.npz``, so the tests can check later engines against
a fixed, recorded oracle.
"""

import subprocess

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from snakejax.controller import ControllerLayout, lee2009  # noqa: E402
from snakejax.gait import GaitConfig  # noqa: E402
from snakejax.kinematics import forward_kinematics, point_positions  # noqa: E402
from snakejax.objective import ObjectiveConfig, rollout  # noqa: E402
from snakejax.terrain import Plane  # noqa: E402

import snakejax as sj  # noqa: E402

F64 = jnp.float64
FIELDS = ("pos", "quat", "vel", "q", "qd", "anchor", "time")


def batch(system, B, seed, clearance=0.02, qmax=1.2, vel_scale=0.5):
    rng = np.random.default_rng(seed)
    s0 = sj.initial_state(system, clearance=clearance)
    nj = system.spec.n_joints
    states = jax.tree_util.tree_map(lambda x: jnp.stack([x] * B), s0)
    states = eqx.tree_at(lambda s: s.q, states, jnp.asarray(rng.uniform(-qmax, qmax, (B, nj)), system.dtype))
    states = eqx.tree_at(lambda s: s.vel, states, jnp.asarray(rng.normal(0, vel_scale, (B, 6)), system.dtype))
    kin = jax.vmap(lambda s: forward_kinematics(system, s))(states)
    anchors = jax.vmap(lambda k: point_positions(system, k))(kin)
    return eqx.tree_at(lambda s: s.anchor, states, anchors)


out = {}


def put(prefix, states, tag):
    for f in FIELDS:
        out[f"{prefix}/{tag}/{f}"] = np.asarray(getattr(states, f))


# 1. Default worm on slope 0.2: contact, sticking anchors, joint limits; 200 steps, every 10 recorded.
system = sj.make_system(terrain=Plane(0.2), dtype=F64)
s = batch(system, 3, 3, clearance=0.01, qmax=1.45)
t = np.arange(200) * 2e-3
amp = np.array([15.0, 30.0, 40.0])
torques = amp[:, None, None] * np.sin(2 * np.pi * t[None, :, None] / 0.5 - (np.arange(9) * 0.7)[None, None, :])
traj = jax.jit(jax.vmap(lambda s, tq: sj.simulate(system, s, tq, 2e-3, 200, stride=10)))(s, jnp.asarray(torques))
put("slope", s, "init")
put("slope", traj.states, "rec")  # (B, 20, ...)
out["slope/torques"] = torques  # (B, n, nj)
out["slope/max_depth"] = np.asarray(traj.max_depth)

# 2. General joint axes, hinge height, velocity friction, downhill plane; candidate 2 blows up.
spec = sj.WormSpec(n_segments=4, n_muscles=2, joint_axes=((0, 1, 0), (0, 0.6, 0.8), (1, 1, 0)), hinge_height=0.2)
system = sj.make_system(spec, contact=sj.ContactParams(friction_model="velocity"), terrain=Plane(-0.1), dtype=F64)
s = batch(system, 3, 4, clearance=0.0)
tau = np.random.default_rng(5).normal(0, 10, (3, 60, 3))
tau[2] *= 1e4
traj = jax.vmap(lambda s, tq: sj.simulate(system, s, tq, 2e-3, 60))(s, jnp.asarray(tau))
put("axes", s, "init")
put("axes", traj.final, "final")
out["axes/torques"] = tau
out["axes/blew_up"] = np.asarray(traj.blew_up)
out["axes/blowup_time"] = np.asarray(traj.blowup_time)

# 3. One step of a 3-segment worm pressed into slope 0.15, with its penetration depth.
system = sj.make_system(sj.WormSpec(n_segments=3, n_muscles=2), terrain=Plane(0.15), dtype=F64)
s = batch(system, 4, 1, clearance=-0.01)
tau = np.random.default_rng(2).normal(0, 20, (4, 2))
new, d = jax.vmap(lambda s, t: sj.integrate.step_with_depth(system, s, t, 2e-3))(s, jnp.asarray(tau))
put("step", s, "init")
put("step", new, "new")
out["step/tau"] = tau
out["step/depth"] = np.asarray(d)

# 4. The objective: lee2009 and two random controllers on a 4-segment worm, slope 0.05, both gaits.
spec = sj.WormSpec(n_segments=4, n_muscles=3)
system = sj.make_system(spec, terrain=Plane(0.05), dtype=F64)
layout = ControllerLayout(n_muscles=3)
rng = np.random.default_rng(10)
thetas = np.stack([lee2009(), *[np.concatenate([rng.uniform(0, 1, 27), [rng.uniform(0.3, 1.2)]]) for _ in range(2)]])
out["objective/thetas"] = thetas
for name, gait in (
    ("hard", GaitConfig(march_time=0.301, max_pause=0.201)),
    ("smooth", GaitConfig(march_time=0.301, max_pause=0.201, pause="pd", switching="smooth")),
):
    cfg = ObjectiveConfig(gait=gait, n_cycles=2)
    n = sj.horizon_steps(cfg, 2e-3)
    res = jax.vmap(lambda th, n=n, cfg=cfg: rollout(system, th, 2e-3, n, layout=layout, config=cfg))(jnp.asarray(thetas))
    for f in ("score", "surrogate", "speed", "distance", "time", "max_roll", "fell", "blew_up", "completed"):
        out[f"objective/{name}/{f}"] = np.asarray(getattr(res, f))

commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
out["commit"] = np.asarray(commit)
np.savez_compressed("tests/data/golden.npz", **out)
print("recorded at", commit, len(out), "arrays")
