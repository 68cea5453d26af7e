"""Batched evaluation: batch-size/position independence, blow-up flagging, caching, bad input."""

import pathlib

import jax.numpy as jnp
import numpy as np
import pytest

import snakejax as sj
from snakejax.control.controller import ControllerLayout, lee2009
from snakejax.control.gait import GaitConfig
from snakejax.engine.evaluate import DEFAULT_DT, as_records, evaluate
from snakejax.engine.xla import compiled_evaluator
from snakejax.task.objective import ObjectiveConfig, Outcome

SHORT = ObjectiveConfig(gait=GaitConfig(march_time=0.4, max_pause=0.2), n_cycles=1)
FIELDS = list(Outcome.__dataclass_fields__)
ROOT = pathlib.Path(__file__).resolve().parents[1]


def _candidates():
    rng = np.random.default_rng(1)
    lo, hi = ControllerLayout().bounds()
    others = lo + (hi - lo) * rng.uniform(size=(3, 28))
    return lee2009(), others


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_result_independent_of_batch_size_and_position(dtype):
    theta, others = _candidates()
    kw = dict(config=SHORT, dtype=dtype, chunk_size=4, slope=0.1, friction=0.8, engine="jax")
    alone = evaluate(theta[None], **kw)
    first = evaluate(np.concatenate([theta[None], others]), **kw)
    last = evaluate(np.concatenate([others, theta[None]]), **kw)
    six = evaluate(np.concatenate([others, others[:2], theta[None]]), **kw)  # two chunks, last padded
    single = evaluate(theta, **kw)
    assert alone.score.shape == (1,) and first.score.shape == (4,) and six.score.shape == (6,)
    assert single.score.shape == () and alone.score.dtype == dtype
    assert not np.any(first.blew_up) and np.all(first.completed)
    for name in FIELDS:
        a = np.asarray(getattr(alone, name))[0]
        np.testing.assert_array_equal(np.asarray(getattr(first, name))[0], a, err_msg=name)
        np.testing.assert_array_equal(np.asarray(getattr(last, name))[3], a, err_msg=name)
        np.testing.assert_array_equal(np.asarray(getattr(six, name))[5], a, err_msg=name)
        np.testing.assert_array_equal(np.asarray(getattr(single, name)), a, err_msg=name)
    # The other candidates are not all equal to it (the batch really mixes different rollouts).
    assert len(set(np.asarray(first.distance).tolist())) == 4
    # Same static config, other slope: the compiled function is reused.
    fn = compiled_evaluator(
        sj.WormSpec(), ControllerLayout(), SHORT, sj.horizon_steps(SHORT, DEFAULT_DT), jnp.dtype(dtype).name,
        False,  # a chunk of 4 is not a multiple of snakejax.physics.algebra.FAST_MATH_LANES: compiled plain
    )
    evaluate(theta, **{**kw, "slope": 0.0})
    assert fn._cache_size() == 1


def test_default_chunk_grows_with_the_batch_without_changing_bits():
    from snakejax.engine.xla import CHUNKS, default_chunk
    from snakejax.physics.algebra import fast_math_safe

    assert [default_chunk(b) for b in (1, 64, 65, 300, 5000)] == [64, 64, 256, 1024, 1024]
    assert default_chunk(100, n_devices=2) == 128
    assert CHUNKS == tuple(sorted(CHUNKS))

    assert fast_math_safe(64) and fast_math_safe(128, 2) and not fast_math_safe(64, 2) and not fast_math_safe(16)
    assert not fast_math_safe(129, 2)
    theta, others = _candidates()
    kw = dict(config=SHORT, dtype=jnp.float32, slope=0.1)
    alone = evaluate(theta[None], **kw)  # chunk 64
    rng = np.random.default_rng(2)
    batch = np.concatenate([others[rng.integers(0, 3, 99)], theta[None]])
    many = evaluate(batch, **kw)  # chunk 256
    for name in FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(many, name))[99], np.asarray(getattr(alone, name))[0], err_msg=name)


def test_blow_up_is_flagged_never_scored():
    theta, _ = _candidates()
    out = evaluate(np.stack([theta, theta]), config=SHORT, dt=0.05, dtype=jnp.float32, chunk_size=2)
    assert np.all(out.blew_up) and not np.any(out.valid)
    np.testing.assert_array_equal(out.score, 0.0)  # NaN-free for optimizers ...
    np.testing.assert_array_equal(out.surrogate, 0.0)
    assert np.all(np.isnan(out.speed)) and np.all(np.isnan(out.distance))  # ... but never a speed
    assert np.all(np.isfinite(out.time)) and float(out.time[0]) < SHORT.max_time
    rec = as_records(out)[0]
    assert rec["blew_up"] is True and rec["score"] is None and rec["speed"] is None and rec["distance"] is None


def test_default_dtype_is_float32_even_with_x64_on():
    """A notebook with ``jax_enable_x64`` on scores what the CLI scores (float32 by default)."""
    import jax

    assert jax.config.jax_enable_x64  # tests/conftest.py turns it on
    theta, _ = _candidates()
    default = evaluate(theta, config=SHORT)
    f32 = evaluate(theta, config=SHORT, dtype="float32")
    assert np.asarray(default.score).dtype == np.float32
    for name in FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(default, name)), np.asarray(getattr(f32, name)), err_msg=name)


def test_bad_input_raises_value_error():
    theta, _ = _candidates()
    with pytest.raises(ValueError, match="period.*outside"):
        evaluate(np.append(theta[:-1], 5.0), config=SHORT)
    with pytest.raises(ValueError, match=r"shape \(28,\)"):
        evaluate(theta[:10], config=SHORT)
    with pytest.raises(ValueError, match="dt"):
        evaluate(theta, config=SHORT, dt=-1e-3)
    with pytest.raises(ValueError, match="friction"):
        evaluate(theta, config=SHORT, friction=-0.5)
    with pytest.raises(ValueError, match="slope"):
        evaluate(theta, config=SHORT, slope=float("nan"))
    with pytest.raises(ValueError, match="muscles"):
        evaluate(theta, config=SHORT, spec=sj.WormSpec(n_muscles=2), layout=ControllerLayout())
    with pytest.raises(ValueError, match="chunk_size"):
        evaluate(theta, config=SHORT, chunk_size=0)
    with pytest.raises(ValueError, match="engine must be one of"):  # the old vmap engine is gone, not ignored
        evaluate(theta, config=SHORT, engine="vmap")
    with pytest.raises(ValueError, match="no candidates"):
        evaluate(np.zeros((0, 28)), config=SHORT)
    # validate=False skips the box, not the physics: an infinite period or a NaN weight is refused.
    with pytest.raises(ValueError, match="period .*not finite: inf"):
        evaluate(np.append(theta[:-1], np.inf), config=SHORT, validate=False)
    with pytest.raises(ValueError, match="not finite: nan"):
        evaluate(np.concatenate([[np.nan], theta[1:]]), config=SHORT, validate=False)
    with pytest.raises(ValueError, match="period .*must be positive, got -1.0"):
        evaluate(np.append(theta[:-1], -1.0), config=SHORT, validate=False)
    wide = evaluate(np.concatenate([[1.5], theta[1:]]), config=SHORT, validate=False)  # out of the box: allowed
    assert np.isfinite(float(wide.time))


@pytest.mark.parametrize("chunk", [64, pytest.param(16, marks=pytest.mark.slow)])
def test_lanes_of_a_chunk_agree_bit_for_bit_over_a_chaotic_horizon(chunk):
    """Lanes 8–15 of a 16-wide chunk once rounded differently from lanes 0–7 (a batched
    ``jnp.linalg.solve``); over three cycles (of a 1-s march) the chaotic rollout turned that
    into 4.58 vs 4.63 length units for this very controller and batch.  Every lane must now
    agree (over 1.2-s marches: no 0.5 or 1 in the objective, so it shares the default's
    kernel build), with
    fast math (chunk 64) and without (chunk 16, not a multiple of
    ``snakejax.physics.algebra.FAST_MATH_LANES``, where fast math would split lanes 8–15 off)."""
    import jax

    # The permeable-body gait the split was found with (docs/data/permeable_gaits/), on its body.
    theta = np.asarray(sj.load_controller(ROOT / "docs" / "data" / "permeable_gaits" / "default_seed0.json").params)
    others = np.asarray(ControllerLayout().sample(jax.random.PRNGKey(1), (chunk,), dtype=jnp.float32))
    cfg = ObjectiveConfig(gait=GaitConfig(march_time=1.2), n_cycles=3)
    kw = dict(config=cfg, dtype=jnp.float32, chunk_size=chunk)
    alone = np.asarray(evaluate(theta[None], **kw).distance)[0]
    for pos in (0, 8, chunk - 1):
        batch = others.copy()
        batch[pos] = theta
        np.testing.assert_array_equal(np.asarray(evaluate(batch, **kw).distance)[pos], alone, err_msg=f"lane {pos}")


def test_an_array_slope_is_refused_by_name():
    """``evaluate(..., slope=array)`` is not numpy's "truth value ambiguous" but a named error."""
    with pytest.raises(ValueError, match=r"Plane.slope must be a scalar, got shape \(2,\)"):
        evaluate(sj.lee2009(), slope=np.array([0.0, 0.1]), n_steps=10)


def test_a_loaded_controller_file_is_evaluated_as_is():
    """What ``load_controller`` returns, ``evaluate`` takes: its parameters on its own worm and layout."""
    import pathlib

    import snakejax as sj

    saved = sj.load_controller(pathlib.Path(__file__).parents[1] / "docs" / "controllers" / "slope02_wave_seed1.json")
    a = evaluate(saved, config=SHORT)
    b = evaluate(saved.params, spec=saved.spec, layout=saved.layout, config=SHORT)
    assert float(a.score) == float(b.score) and np.shape(a.score) == ()
