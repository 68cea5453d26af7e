"""The fused CPU kernel: lowering rules against JAX, rollout parity, lane independence,
blow-ups, recording, the build cache and the fallback to the pure-JAX engine."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gradcheck import assert_matches_central_differences
from jax import lax

import snakejax as sj
from snakejax.control.controller import ControllerLayout, lee2009
from snakejax.engine import evaluate as ev
from snakejax.engine import fused
from snakejax.kernel import build, codegen
from snakejax.kernel import rollout as kr

needs_kernel = pytest.mark.skipif(not build.enabled() or build.compiler() is None,
                                  reason="kernel disabled (SNAKEJAX_KERNEL=0) or no C++ compiler")
LAYOUT = ControllerLayout(n_muscles=3)
DT = 2e-3
"""The step of the kernel-vs-JAX and gradient checks (they test the engines' agreement, not the
default dt, and cost 4x fewer steps at 2 ms than at the 0.5-ms default)."""
PARITY = dict(n_steps=250, dtype="float64")
PARITY_BATCH = 64
"""Horizon, dtype and batch of the rollout parity test's float64 JAX program; the blow-up and
missing-compiler tests use them too (contact and dt are traced), so they compile nothing new."""


def _thetas(n, seed=0):
    return np.asarray(LAYOUT.sample(jax.random.PRNGKey(seed), (n,)), np.float64)


def _prims(n_loop):
    """Every lowering rule the engine needs, on one candidate's (4,) float, (4,) int, () uint."""

    def fn(x, y, i, u):
        fin = jnp.where(jnp.isfinite(x), x, 0.5)
        M = jnp.arange(16.0, dtype=x.dtype).reshape(4, 4) / 7
        loop = lax.scan(lambda c, _: (c * 0.5 + fin, None), jnp.zeros_like(x), None, length=n_loop)[0]
        h = u ^ (u >> 7)
        h = (h * jnp.uint32(0x9E3779B1)) ^ (h << 3)
        three = lax.select_n(jnp.abs(i[0]) % 3, x, y, x * y)
        return {
            "arith": jnp.stack([x + y, x - y, x * y, x / y, -x]),
            "minmax": jnp.stack([jnp.maximum(x, y), jnp.minimum(x, y), jnp.abs(x), jnp.sign(x), jnp.clip(x, -1, 1)]),
            "rem_floor": jnp.stack([jnp.fmod(fin, y), jnp.floor(fin), jnp.sqrt(jnp.abs(fin)), fin**3, fin**-2]),
            "transc": jnp.stack([jnp.exp(fin / 10), jnp.log(jnp.abs(fin) + 1), jnp.sin(fin), jnp.cos(fin),
                                 jnp.tanh(fin), jnp.arctan2(fin, y), jnp.arcsin(jnp.clip(fin / 4, -1, 1)),
                                 jax.nn.sigmoid(fin), lax.rsqrt(jnp.abs(fin) + 1)]),
            "cmp": jnp.stack([x < y, x != y, x >= y, jnp.isfinite(x), (x > 0) & (y > 0), ~(x > 0)]),
            "select": jnp.stack([jnp.where(x > 0, x, y), three]),
            "convert": jnp.stack([fin.astype(jnp.int32).astype(x.dtype), i.astype(x.dtype), (x > 0).astype(x.dtype)]),
            "bits": lax.bitcast_convert_type(x, jnp.int32 if x.dtype == jnp.float32 else jnp.int64),
            "hash": h,
            "reduce": jnp.stack([jnp.sum(fin), jnp.max(fin), jnp.min(fin), jnp.dot(M, fin)[2]]),
            "shape": jnp.concatenate([jnp.transpose(jnp.stack([fin, y]))[::-1, 0], jnp.broadcast_to(fin[1], (2,))]),
            # fmod's vector path (|a/b| < 2^29) and its libm lanes (beyond, b = 0 or inf, NaN, inf, -0).
            "fmod": jnp.stack([jnp.fmod(x, y), jnp.fmod(x * 4e8, y), jnp.fmod(x * 1e9, y), jnp.fmod(x, y * 0),
                               jnp.fmod(x, y / 0), jnp.fmod(-x, 0.25 * y)]),
            "cond": lax.cond(x[0] > 0, lambda: fin * 2, lambda: y - 1),
            "loop": loop,
        }

    return fn


def _prim_inputs(C, dtype, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(C, 4)) * 3
    x[3] = [np.nan, np.inf, -np.inf, -0.0]
    x[:8, 0] = np.abs(x[:8, 0]) + 0.1  # a group where every lane takes one branch
    x[8:16, 0] = -np.abs(x[8:16, 0]) - 0.1  # and one where every lane takes the other
    y = rng.normal(size=(C, 4)) + np.sign(rng.normal(size=(C, 4))) * 0.5
    i = rng.integers(-50, 50, size=(C, 4)).astype(np.int32)
    u = rng.integers(0, 2**32, size=C, dtype=np.uint64).astype(np.uint32)
    return [np.asarray(x, dtype), np.asarray(y, dtype), i, u]


@needs_kernel
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_lowering_rules_match_jax(dtype):
    C, n = 37, 7
    args = _prim_inputs(C, dtype)
    kern = kr.make_kernel(_prims(codegen.RUNTIME_LENGTH), [a[0] for a in args], [], dtype)
    got = kern.numpy(args, [], n)
    want = jax.vmap(_prims(n))(*[jnp.asarray(a) for a in args])
    ffi = kern.ffi([jnp.asarray(a) for a in args], [], n)
    for k in want:
        g, w = np.asarray(got[k]), np.asarray(want[k])
        assert g.shape == w.shape and g.dtype == w.dtype, k
        np.testing.assert_array_equal(np.asarray(ffi[k]), g, err_msg=f"{k}: ffi and direct calls differ")
        if k in ("transc", "reduce"):  # libm / libmvec: a few ulp; XLA may sum a dot in another order
            np.testing.assert_allclose(g, w, rtol=4e-6 if dtype == "float32" else 1e-13, atol=1e-30, err_msg=k)
        else:  # IEEE operations, comparisons, conversions, selects: bit for bit (NaN where NaN)
            np.testing.assert_array_equal(g, w, err_msg=k)


@needs_kernel
def test_unsupported_primitive_is_named():
    def fn(x):
        return jnp.cumsum(x) + lax.scan(lambda c, _: (c, None), x, None, length=codegen.RUNTIME_LENGTH)[0]

    with pytest.raises(codegen.UnsupportedPrimitive, match="cumsum"):
        kr.make_kernel(fn, [np.zeros(3, np.float32)], [], "float32")


@needs_kernel
@pytest.mark.parametrize("ground", [{"slope": 0.1}, pytest.param({"terrain": sj.Bumps(height=0.05, seed=3)},
                                                                   marks=pytest.mark.slow)], ids=["slope", "bumps"])
def test_rollout_matches_jax_engine(ground):
    """250 steps with contact, stiction (anchor friction), joint limits and a slope or bumps:
    float64 kernel = float64 JAX engine to 1e-9; float32 kernel as close to float64 as JAX."""
    th = _thetas(PARITY_BATCH, seed=1)
    ref = ev.evaluate(th, engine="jax", **PARITY, **ground)
    k64 = ev.evaluate(th, engine="kernel", **PARITY, **ground)
    assert not np.asarray(ref.blew_up).any()
    for name in ("distance", "lateral_drift", "max_roll", "heading_error", "pause_bend"):
        np.testing.assert_allclose(np.asarray(getattr(k64, name)), np.asarray(getattr(ref, name)), rtol=0, atol=1e-9)
    for name in ("fell", "blew_up", "completed"):
        np.testing.assert_array_equal(np.asarray(getattr(k64, name)), np.asarray(getattr(ref, name)))
    k32 = ev.evaluate(th, n_steps=250, dtype="float32", engine="kernel", **ground)
    j32 = ev.evaluate(th, n_steps=250, dtype="float32", engine="jax", **ground)
    err_k = np.median(np.abs(np.asarray(k32.distance, np.float64) - np.asarray(ref.distance)))
    err_j = np.median(np.abs(np.asarray(j32.distance, np.float64) - np.asarray(ref.distance)))
    assert err_k <= 2 * err_j + 1e-7, (err_k, err_j)


@pytest.fixture(scope="module")
def grad_problem():
    """The gradient checks' 4-segment worm on a 0.05 slope, its short objective, and a
    JAX-engine ledger over it: the float64 reverse-mode reference, compiled once (chunks of 4)
    for the gradient and ledger tests below."""
    import sys

    from snakejax.engine.ground import ground_system
    from snakejax.search.ledger import Ledger

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))
    from engine_ab import short_objective

    cfg, spec = short_objective(), sj.WormSpec(n_segments=4, n_muscles=3)
    system = ground_system(spec, sj.ContactParams(), 0.05, jnp.float64)
    n = sj.horizon_steps(cfg, DT)
    return cfg, spec, system, n, Ledger(system, DT, n, LAYOUT, cfg, chunk=4, engine="jax")


@needs_kernel
def test_programs_differing_only_in_numbers_share_one_library(grad_problem):
    """Constants are read from run-time tables (codegen.Lowering.const): two pause gains of
    the gradient test's 4-segment worm and objective have one C++ source and one library (the
    gradient test's), and the second kernel still equals the JAX engine with its own gain; a
    plain number (0.5 here) stays a literal shared by value, others get an entry per use."""
    import dataclasses

    base, spec = grad_problem[:2]
    th = _thetas(8, seed=5)
    kw = dict(spec=spec, n_steps=300, dt=DT, slope=0.05, dtype="float64")  # the pause starts at step 250
    runs = []
    for kp in (base.gait.kp, 0.8 * base.gait.kp):
        cfg = dataclasses.replace(base, gait=dataclasses.replace(base.gait, kp=kp))
        kern, _ = fused.kernel_for("kernel", spec, LAYOUT, cfg, jnp.dtype("float64"), sj.Plane(0.05), sj.ContactParams())
        runs.append((kern, np.asarray(ev.evaluate(th, config=cfg, engine="kernel", **kw).distance)))
    j = ev.evaluate(th, config=cfg, engine="jax", **kw)
    np.testing.assert_allclose(runs[1][1], np.asarray(j.distance), rtol=0, atol=1e-9)
    (ka, da), (kb, db) = runs
    assert ka.library == kb.library and ka.source == kb.source
    assert not np.array_equal(da, db)
    assert any(not np.array_equal(a, b) for a, b in zip(ka.constants, kb.constants, strict=True))
    low = codegen.Lowering("float32")
    assert low.const(0.5, "float32") == low.const(0.5, "float32") and not low.lifted
    assert low.const(0.3, "float32") != low.const(0.3, "float32") and low.lifted["float32"] == [np.float32(0.3)] * 2


@needs_kernel
def test_lanes_are_independent_of_batch_position_size_and_threads():
    th = _thetas(45, seed=2)
    full = ev.evaluate(th, n_steps=300, dtype="float32", engine="kernel")
    perm = np.random.default_rng(0).permutation(len(th))
    permuted = ev.evaluate(th[perm], n_steps=300, dtype="float32", engine="kernel")
    part = ev.evaluate(th[5:18], n_steps=300, dtype="float32", engine="kernel")
    kern, shared = fused.kernel_for("kernel", sj.WormSpec(), LAYOUT, sj.ObjectiveConfig(), jnp.dtype("float32"),
                                  sj.Plane(0.0), sj.ContactParams())
    args = fused.kernel_lanes(th, np.float32)
    shared = [np.asarray(x) for x in shared] + [np.float32(sj.DEFAULT_DT)]
    one = kern.numpy(args, shared, 300, threads=1)
    three = kern.numpy(args, shared, 300, threads=3)
    for name in ("score", "distance", "max_roll", "fell"):
        a = np.asarray(getattr(full, name))
        np.testing.assert_array_equal(np.asarray(getattr(permuted, name)), a[perm])
        np.testing.assert_array_equal(np.asarray(getattr(part, name)), a[5:18])
        np.testing.assert_array_equal(getattr(one, name), a)
        np.testing.assert_array_equal(getattr(three, name), a)


@needs_kernel
def test_blowups_are_flagged_as_in_the_jax_engine():
    th = _thetas(PARITY_BATCH, seed=3)  # both engines' programs are the parity test's
    stiff = sj.ContactParams(stiffness=5e5, damping=10.0)
    kw = dict(dt=0.01, contact=stiff, validate=True, **PARITY)
    k = ev.evaluate(th, engine="kernel", **kw)
    j = ev.evaluate(th, engine="jax", **kw)
    assert np.asarray(j.blew_up).all()
    np.testing.assert_array_equal(np.asarray(k.blew_up), np.asarray(j.blew_up))
    np.testing.assert_array_equal(np.asarray(k.score), 0.0)
    assert np.isnan(np.asarray(k.speed)).all()
    np.testing.assert_allclose(np.asarray(k.time), np.asarray(j.time), rtol=0, atol=1e-12)


@needs_kernel
def test_trajectory_is_the_scored_rollout():
    out = ev.evaluate(lee2009(), dtype="float32", engine="kernel")
    # Every step recorded, as the figures record (their kernel build is shared).
    system, again, frames = ev.evaluate_trajectory(lee2009(), dtype="float32", engine="kernel", frame_dt=sj.DEFAULT_DT)
    for name in sj.Outcome.__dataclass_fields__:
        np.testing.assert_array_equal(np.asarray(getattr(again, name)), np.asarray(getattr(out, name)), err_msg=name)
    assert frames.pos.shape[-1] == frames.time.shape[-1] > 100
    np.testing.assert_allclose(np.diff(np.asarray(frames.time)), sj.DEFAULT_DT, rtol=0, atol=2e-6)  # float32 clock


def test_engine_argument_is_checked():
    with pytest.raises(ValueError, match="engine must be one of"):
        ev.evaluate(lee2009(), engine="fast")


@pytest.mark.slow  # ~26 s; CI's second step runs the evaluation tests with SNAKEJAX_KERNEL=0
def test_disabled_kernel_falls_back_silently(monkeypatch):
    monkeypatch.setenv("SNAKEJAX_KERNEL", "0")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        auto = ev.evaluate(lee2009(), n_steps=200)
    jx = ev.evaluate(lee2009(), n_steps=200, engine="jax")
    assert float(auto.distance) == float(jx.distance)
    with pytest.raises(build.KernelUnavailable, match="SNAKEJAX_KERNEL=0"):
        ev.evaluate(lee2009(), n_steps=200, engine="kernel")


def test_missing_compiler_warns_once_and_falls_back(monkeypatch, tmp_path):
    monkeypatch.setenv("CXX", str(tmp_path / "no-such-compiler"))
    monkeypatch.setenv("SNAKEJAX_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("SNAKEJAX_KERNEL", raising=False)
    monkeypatch.setattr(build, "_warned", set())
    fused.kernel_evaluator.cache_clear()  # no kernel in memory, none in the empty cache folder
    # The compiler is looked for before any code is generated (seconds of tracing and lowering).
    monkeypatch.setattr(kr, "generate", lambda *a, **k: pytest.fail("kernel code generated without a compiler"))
    th, kw = _thetas(PARITY_BATCH, seed=1), PARITY  # the JAX program is the parity test's
    try:
        with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler"):
            auto = ev.evaluate(th, **kw)
        jx = ev.evaluate(th, engine="jax", **kw)
        np.testing.assert_array_equal(np.asarray(auto.distance), np.asarray(jx.distance))
        with pytest.raises(build.KernelUnavailable, match="no C\\+\\+ compiler"):
            ev.evaluate(th, engine="kernel", **kw)
    finally:
        fused.kernel_evaluator.cache_clear()


@needs_kernel
def test_build_cache_reuses_the_library(monkeypatch, tmp_path):
    monkeypatch.setenv("SNAKEJAX_CACHE", str(tmp_path))
    src = build.compose("static void kernel_group(const void* const* in, void* const* out, int64_t n_steps) {}\n",
                        [], [], 8, 32)
    lib = build.build(src, libs=("-lm",))
    stamp = os.stat(lib).st_mtime_ns
    assert build.build(src, libs=("-lm",)) == lib and os.stat(lib).st_mtime_ns == stamp
    # Another source is another library (its key names the file; building it would take as long).
    assert lib.name == f"snakejax_{build.library_key(src + '-lm')}.so"  # source + " ".join(libs)
    assert build.library_key(src + "\n// changed\n-lm") != build.library_key(src + "-lm")
    assert sorted(p.suffix for p in tmp_path.iterdir() if p.name.startswith(lib.stem)) == [".cc", ".lock", ".so"]


@needs_kernel
def test_gradient_kernel_matches_jax_and_finite_differences(grad_problem):
    """The value-and-gradient kernel (jax.grad through kernel_objective's custom_vjp) equals
    the JAX engine's checkpointed reverse mode (:func:`snakejax.rollout_value_and_grad`, here
    through the JAX ledger) in float64 and agrees with central differences where the rollout
    is smooth; its value is the rollout kernel's, bit for bit.  A 4-segment worm keeps the
    build short."""
    from snakejax.engine.gradients import kernel_objective

    cfg, spec, _, _, reference = grad_problem
    fobj = kernel_objective(spec=spec, config=cfg, dtype="float64", slope=0.05, dt=DT)
    th = _thetas(8, seed=4)
    value = np.asarray(fobj(th))
    grad = np.asarray(jax.grad(lambda x: jnp.sum(fobj(x)))(th))
    tape = fobj.pair.grad_kernel  # every step's start state on the tape: memory linear in the horizon
    assert tape.tape_bytes(2000) - tape.tape_bytes(1000) == tape.tape_bytes(1000) - tape.tape_bytes(0) > 0
    v2, g2 = fobj.value_and_grad(th)
    np.testing.assert_array_equal(np.asarray(v2), value)
    np.testing.assert_array_equal(np.asarray(g2), grad)
    surrogate, _, g_jax = reference.evaluate(th, gradient=True)
    assert np.abs(g_jax).max() > 0
    np.testing.assert_allclose(value, surrogate, rtol=0, atol=1e-10)
    np.testing.assert_allclose(grad, g_jax, rtol=1e-8, atol=1e-8 * np.abs(g_jax).max())
    # Weights only: the period has kinks (see snakejax.engine.gradients).
    assert_matches_central_differences(fobj, th, grad, (0, 3, 10), min_checked=12)


def test_unusable_cache_falls_back_to_the_temporary_directory(monkeypatch, tmp_path):
    (tmp_path / "a-file").write_text("not a folder")
    monkeypatch.setenv("SNAKEJAX_CACHE", str(tmp_path / "a-file" / "cache"))  # mkdir fails, even as root
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    root = build._writable_cache()
    assert root.parent == tmp_path / "tmp" and os.access(root, os.W_OK)


@needs_kernel
def test_ledger_runs_the_kernel_and_agrees_with_the_jax_engine(grad_problem):
    """The optimizer comparison's ledger takes the fused kernels where they run its system
    (the 4-segment worm of the gradient test above, so the builds are shared): values and
    gradients equal the JAX engine's in float64, every row is recorded once, and a system
    whose leaves differ from its spec's stays on the JAX engine."""
    import equinox as eqx

    from snakejax.search.ledger import Ledger

    cfg, _, system, n, plain = grad_problem
    fast = Ledger(system, DT, n, LAYOUT, cfg, chunk=4)
    assert fast.engine == "kernel" and plain.engine == "jax"
    th = _thetas(5, seed=4)
    s_k, sc_k, g_k = fast.evaluate(th, run_id=1, gradient=True)
    s_j, sc_j, g_j = plain.evaluate(th, run_id=1, gradient=True)
    np.testing.assert_allclose(s_k, s_j, rtol=0, atol=1e-10)
    np.testing.assert_allclose(sc_k, sc_j, rtol=0, atol=1e-10)
    np.testing.assert_allclose(g_k, g_j, rtol=1e-8, atol=1e-8 * np.abs(g_j).max())
    v_k, _ = fast.evaluate(th[:3], run_id=2)
    np.testing.assert_array_equal(v_k, s_k[:3])  # the value kernel is the gradient kernel's forward pass
    table = fast.table()
    assert len(table["kind"]) == 8 and list(np.unique(table["run"])) == [1, 2]
    damped = eqx.tree_at(lambda s: s.joint_damping, system, system.joint_damping * 2)
    assert Ledger(damped, DT, n, LAYOUT, cfg, chunk=4).engine == "jax"
    with pytest.raises(ValueError, match="plain system"):
        Ledger(damped, sj.DEFAULT_DT, n, LAYOUT, cfg, chunk=4, engine="kernel")
