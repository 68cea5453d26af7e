"""Sharding the batch over (forced) host devices gives the unsharded results (issue 7)."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    import snakejax as sj
    from snakejax import sharding
    from snakejax.model.state import broadcast_state
    from snakejax.control.controller import ControllerLayout
    from snakejax.control.gait import GaitConfig
    from snakejax.task.objective import ObjectiveConfig

    assert len(jax.devices()) == 2, jax.devices()
    spec = sj.WormSpec(n_segments=4, n_muscles=3)
    system = sj.make_system(spec, dtype=jnp.float64)
    n = 30
    rng = np.random.default_rng(0)
    # B = 16: both programs run whole SIMD vectors per lane -> bit-identical.
    s16 = broadcast_state(sj.initial_state(system, clearance=0.01), (16,))
    tq16 = jnp.asarray(rng.normal(0, 20, (n, 3, 16)))
    ref = sj.simulate(system, s16, tq16, 2e-3, n)
    got = sharding.sharded_simulate(system, s16, tq16, 2e-3, n)
    shards = len(got.final.pos.sharding.device_set)
    same = all(bool(np.array_equal(a, b)) for a, b in zip(jax.tree_util.tree_leaves(ref.final),
                                                            jax.tree_util.tree_leaves(got.final)))
    # B = 5 is padded to 6 (3 lanes per device): vector-remainder code differs in rounding only.
    B = 5
    s0, tq = jax.tree_util.tree_map(lambda x: x[..., :B], (s16, tq16))
    ref5 = sj.simulate(system, s0, tq, 2e-3, n)
    got5 = sharding.sharded_simulate(system, s0, tq, 2e-3, n)
    err5 = max(float(np.max(np.abs(a - b))) for a, b in zip(jax.tree_util.tree_leaves(ref5.final),
                                                           jax.tree_util.tree_leaves(got5.final)))
    layout = ControllerLayout(n_muscles=3)
    thetas = layout.sample(jax.random.PRNGKey(1), (B,), jnp.float64)
    cfg = ObjectiveConfig(gait=GaitConfig(march_time=0.05, max_pause=0.03), n_cycles=1)
    m = sj.horizon_steps(cfg, 2e-3)
    o_ref = sj.rollout(system, thetas, 2e-3, m, config=cfg)
    o_got = sharding.sharded_rollout(system, thetas, 2e-3, m, config=cfg)
    same_o = all(bool(np.allclose(np.asarray(getattr(o_ref, k)), np.asarray(getattr(o_got, k)), rtol=1e-12,
                                  atol=1e-14, equal_nan=True))
                 for k in ("score", "speed", "time", "max_roll", "fell", "completed"))
    # snakejax.evaluate splits each chunk over the devices by itself: same bits as one device.
    from snakejax.engine.evaluate import evaluate
    # (A different program than evaluate's own, so compared to rounding in float64.)
    th16 = np.asarray(layout.sample(jax.random.PRNGKey(2), (16,), jnp.float64))
    e_got = evaluate(th16, spec=spec, config=cfg, dtype=jnp.float64, chunk_size=16)
    one_dev = jax.jit(lambda t: sj.rollout(system, t, 2e-3, m, config=cfg), device=jax.devices()[0])
    e_ref = one_dev(jnp.asarray(th16))
    same_eval = bool(np.allclose(np.asarray(e_got.distance), np.asarray(e_ref.distance), rtol=1e-10, atol=1e-13))
    print(json.dumps(dict(devices=len(jax.devices()), shards=shards, same=same, same_outcome=same_o,
                          err5=err5, batch=int(got5.final.pos.shape[-1]), same_eval=same_eval)))
    """
)


@pytest.mark.slow  # ~1 min in a subprocess; multi-process sharing is in test_multihost
def test_sharded_equals_unsharded_on_two_host_devices():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=1800)  # a hang guard only
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["devices"] == 2
    assert res["batch"] == 5
    assert res["shards"] == 2
    assert res["same"], res
    assert res["err5"] < 1e-12, res
    assert res["same_outcome"], res
    assert res["same_eval"], res


def test_padding_helpers():
    import jax.numpy as jnp

    from snakejax import sharding

    assert sharding.padded_size(5, 2) == 6 and sharding.padded_size(4, 2) == 4
    x = jnp.arange(10.0).reshape(2, 5)
    p = sharding.pad_last(x, 6)
    np.testing.assert_array_equal(p[:, -1], x[:, -1])
    np.testing.assert_array_equal(sharding.unpad(p, 5), x)
