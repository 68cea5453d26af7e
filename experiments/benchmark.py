"""Throughput benchmark: snakejax against MuJoCo (and MJX where installed) on the same CPU.

Measures, in one run so that ratios are meaningful on a shared machine:

* snakejax forward throughput in candidate-steps/s for a batch of worms under open-loop
  travelling-wave torques (float32 and float64), compile time, peak temporary memory, for
  two implementations of the same physics: ``"impl": "vmap"`` (the reference per-worm
  step under ``jax.vmap``) and ``"impl": "soa"`` (:mod:`snakejax.physics.soa`, batch-last
  structure of arrays);
* the reverse-mode gradient cost of an SoA rollout (``rollout_soa`` surrogate with
  ``jax.checkpoint`` blocks) relative to its forward pass;
* the cost of a gradient of a short-horizon rollout relative to its forward pass, in
  reverse mode (with and without checkpointing) and forward mode (jvp over 28 directions);
* MuJoCo (``mujoco.rollout``, Euler integrator, ground contact) with 1 and 2 threads on the
  same worm, dt and controls; MJX on CPU if ``mujoco.mjx`` imports (in a subprocess with a
  time limit, ``--mjx-timeout``);
* XLA's FLOP count per candidate-step and the fraction of the machine's measured float32
  matmul peak that it represents.

Usage::

    python experiments/benchmark.py [--quick] [--json] [--out results/benchmark]

``--quick`` (< 2 min) measures batch 4096 float32 forward (both implementations), the
SoA gradient ratio, and MuJoCo with 2 threads.  Ratios against MuJoCo are printed from
numbers measured in the same run (the machine may be shared).  ``--json`` prints one JSON object ``{"machine": ..., "results": [...]}``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import time


def _devices_from_argv(argv) -> int:
    """``--devices N`` must act before jax is imported (it sets XLA's host device count)."""
    for i, a in enumerate(argv):
        if a == "--devices" and i + 1 < len(argv):
            return int(argv[i + 1])
        if a.startswith("--devices="):
            return int(a.split("=", 1)[1])
    return 1


N_DEVICES = _devices_from_argv(sys.argv[1:])
if N_DEVICES > 1:
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={N_DEVICES}"
    ).strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import snakejax as sj  # noqa: E402
from snakejax.physics import soa  # noqa: E402
from snakejax.control.controller import ControllerLayout, lee2009  # noqa: E402
from snakejax.control.gait import GaitConfig  # noqa: E402
from snakejax.model.mjcf import worm_mjcf  # noqa: E402
from snakejax.task.objective import ObjectiveConfig, rollout  # noqa: E402

PERIOD = 0.7
PHASE = 1.2
AMPLITUDE = 25.0


def wave_torques(n_steps, dt, nj, muscle_map, amplitudes):
    """(B, n_steps, nj) travelling-wave joint torques, one amplitude per candidate."""
    t = np.arange(n_steps) * dt
    lag = np.arange(muscle_map.shape[1]) * PHASE
    muscles = np.sin(2 * np.pi * t[:, None] / PERIOD - lag[None])  # (n, nm)
    joints = muscles @ muscle_map.T  # (n, nj)
    return amplitudes[:, None, None] * joints[None]


def _timeit(fn, *args, repeats=3):
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def _measured(fn, args, batch, n_steps, threads=None, **record):
    """Compile ``fn`` ahead of time, time it (best of 2) and return the benchmark record."""
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    secs = _timeit(compiled, *args, repeats=2)
    return dict(
        engine="snakejax", batch=batch, threads=threads, n_steps=n_steps, seconds=secs,
        candidate_steps_per_s=batch * n_steps / secs, compile_s=compile_s,
        temp_bytes=getattr(mem, "temp_size_in_bytes", None) if mem is not None else None, **record,
    )


def snakejax_forward(batch, dtype, n_steps, dt):
    system = sj.make_system(dtype=dtype)
    s0 = sj.initial_state(system)
    mm = np.asarray(system.muscle_map)
    amps = jnp.asarray(np.linspace(10, 30, batch), dtype)
    lag = jnp.arange(mm.shape[1], dtype=dtype) * PHASE

    def one(a):
        prog = lambda t: system.muscle_map @ (a * jnp.sin(2 * jnp.pi * t / PERIOD - lag))  # noqa: E731
        return sj.simulate(system, s0, prog, dt, n_steps, stride=n_steps).final.pos

    return _measured(jax.jit(jax.vmap(one)), (amps,), batch, n_steps, impl="vmap", dtype=jnp.dtype(dtype).name,
                     mode="forward")


def soa_wave_program(system, amps):
    """The travelling wave of :func:`wave_torques` as a batch-last program ``t (B,) -> (nj, B)``."""
    mm = np.asarray(system.muscle_map)
    lag = np.arange(mm.shape[1]) * PHASE

    def prog(t):
        muscles = [amps * jnp.sin(2 * jnp.pi * t / PERIOD - float(l)) for l in lag]
        return jnp.stack([sum(float(mm[j, k]) * muscles[k] for k in range(mm.shape[1]) if mm[j, k]) for j in range(mm.shape[0])])

    return prog


def soa_forward(batch, dtype, n_steps, dt, fast_math=True):
    """The same workload on the batch-last engine: torques computed per step, batch last.

    ``fast_math``: compiled with :data:`snakejax.physics.soa.FAST_MATH_OPTIONS` (``impl`` "soa", what
    ``evaluate`` runs) or plain ``jax.jit`` (``impl`` "soa-plain")."""
    system = sj.make_system(dtype=dtype)
    s0 = soa.broadcast_soa(sj.initial_state(system), batch)
    prog = soa_wave_program(system, jnp.asarray(np.linspace(10, 30, batch), dtype))
    fn = soa.jit(lambda s: soa.simulate_soa(system, s, prog, dt, n_steps).final.pos, fast_math=fast_math)
    return _measured(fn, (s0,), batch, n_steps, impl="soa" if fast_math else "soa-plain", fast_math=fast_math,
                     dtype=jnp.dtype(dtype).name, mode="forward")


def soa_rollout_forward(batch, dtype, n_steps, dt):
    """The objective's own rollout (:func:`snakejax.physics.soa.rollout_soa`: tent controllers, march/pause
    gait, roll monitor; what ``evaluate`` runs) for ``batch`` random controllers."""
    system = sj.make_system(dtype=dtype)
    layout = ControllerLayout()
    thetas = jnp.asarray(layout.sample(jax.random.PRNGKey(0), (batch,), dtype=dtype), dtype)
    fast = soa.fast_math_safe(batch)
    fn = soa.jit(lambda th: soa.rollout_soa(system, th, dt, n_steps, layout=layout).distance, fast_math=fast)
    return _measured(fn, (thetas,), batch, n_steps, impl="soa" if fast else "soa-plain", fast_math=fast,
                     dtype=jnp.dtype(dtype).name, mode="rollout_forward")


def soa_sharded_forward(batch, dtype, n_steps, dt):
    """:func:`soa_forward` with the batch sharded over all host devices (``--devices N``):
    one XLA:CPU program runs its loops on one thread, N devices use N cores."""
    from snakejax import sharding

    system = sj.make_system(dtype=dtype)
    (s0, amps), _ = sharding.shard_batch(
        (soa.broadcast_soa(sj.initial_state(system), batch), jnp.asarray(np.linspace(10, 30, batch), dtype))
    )
    n_dev = len(jax.devices())
    fast = soa.fast_math_safe(batch, n_dev)
    fn = soa.jit(lambda s, amps: soa.simulate_soa(system, s, soa_wave_program(system, amps), dt, n_steps).final.pos,
                 fast_math=fast)
    return _measured(fn, (s0, amps), batch, n_steps, threads=n_dev, devices=n_dev, impl="soa", fast_math=fast,
                     dtype=jnp.dtype(dtype).name, mode="forward")


def soa_step_flops(dtype, B=4096):
    """XLA's FLOP and transcendental estimate for one SoA step, per candidate."""
    system = sj.make_system(dtype=dtype)
    s0 = soa.broadcast_soa(sj.initial_state(system), B)
    fn = soa.jit(lambda s: soa.step(system, s, jnp.zeros((9, B), dtype), 2e-3))
    ca = fn.lower(s0).compile().cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return float(ca.get("flops", float("nan"))) / B, float(ca.get("bytes accessed", float("nan"))) / B


def soa_gradient_cost(batch, dtype, dt):
    """Reverse-mode d(sum surrogate)/d(thetas) of ``rollout_soa`` (checkpointed) vs its forward pass."""
    cfg = ObjectiveConfig(gait=GaitConfig(march_time=0.5, max_pause=0.3, pause="pd", switching="smooth"), n_cycles=1)
    n = int(np.ceil(cfg.max_time / dt)) + 4
    k = int(np.sqrt(n))
    n = -(-n // k) * k
    system = sj.make_system(dtype=dtype)
    thetas = jnp.asarray(np.repeat(lee2009()[None], batch, 0), dtype)
    f = lambda th: jnp.sum(soa.rollout_soa(system, th, dt, n, config=cfg, checkpoint_every=k).surrogate)  # noqa: E731
    fwd = soa.jit(f, fast_math=soa.fast_math_safe(batch))
    rev = soa.jit(jax.grad(f), fast_math=soa.fast_math_safe(batch))
    out = []
    t_fwd = _timeit(fwd, thetas, repeats=2)
    for mode, fn in (("forward", fwd), ("reverse_checkpointed", rev)):
        secs = t_fwd if mode == "forward" else _timeit(fn, thetas, repeats=2)
        mem = fn.lower(thetas).compile().memory_analysis()
        out.append(
            dict(
                engine="snakejax",
                impl="soa",
                batch=batch,
                dtype=jnp.dtype(dtype).name,
                mode=mode if mode != "forward" else "rollout_forward",
                threads=None,
                n_steps=n,
                seconds=secs,
                candidate_steps_per_s=batch * n / secs,
                cost_vs_forward=secs / t_fwd,
                temp_bytes=getattr(mem, "temp_size_in_bytes", None) if mem is not None else None,
            )
        )
    return out


def step_flops(dtype):
    """XLA's FLOP estimate for one vmapped step, per candidate."""
    system = sj.make_system(dtype=dtype)
    s0 = sj.initial_state(system)
    B = 256
    states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + x.shape), s0)
    fn = jax.jit(jax.vmap(lambda s: sj.step(system, s, jnp.zeros(9, dtype), 2e-3)))
    ca = fn.lower(states).compile().cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return float(ca.get("flops", float("nan"))) / B


def matmul_peak():
    n = 2048
    a = jnp.ones((n, n), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    secs = _timeit(f, a, repeats=3)
    return 2 * n**3 / secs


def gradient_cost(batch, dtype, dt):
    """Reverse / forward-mode cost of d(surrogate)/d(θ) relative to the forward pass."""
    cfg = ObjectiveConfig(gait=GaitConfig(march_time=0.5, max_pause=0.3, pause="pd", switching="smooth"), n_cycles=1)
    n = int(np.ceil(cfg.max_time / dt)) + 4
    system = sj.make_system(dtype=dtype)
    layout = ControllerLayout()
    thetas = jnp.asarray(np.repeat(lee2009()[None], batch, 0), dtype)
    f = lambda th: rollout(system, th, dt, n, layout=layout, config=cfg).surrogate  # noqa: E731
    k = int(np.sqrt(n))
    f_ck = lambda th: rollout(system, th, dt, n, layout=layout, config=cfg, checkpoint_every=k).surrogate  # noqa: E731
    fwd = jax.jit(jax.vmap(f))
    rev = jax.jit(jax.vmap(jax.grad(f)))
    rev_ck = jax.jit(jax.vmap(jax.grad(f_ck)))
    jvp = jax.jit(jax.vmap(jax.jacfwd(f)))
    out = []
    t_fwd = _timeit(fwd, thetas, repeats=2)
    n_steps = n
    for mode, fn in (("forward", fwd), ("reverse", rev), ("reverse_checkpointed", rev_ck), ("jvp", jvp)):
        secs = t_fwd if mode == "forward" else _timeit(fn, thetas, repeats=2)
        mem = fn.lower(thetas).compile().memory_analysis()
        out.append(
            dict(
                engine="snakejax",
                impl="vmap",
                batch=batch,
                dtype=jnp.dtype(dtype).name,
                mode=mode,
                threads=None,
                n_steps=n_steps,
                seconds=secs,
                candidate_steps_per_s=batch * n_steps / secs,
                cost_vs_forward=secs / t_fwd,
                temp_bytes=getattr(mem, "temp_size_in_bytes", None) if mem is not None else None,
            )
        )
    return out


def mujoco_rollout(batch, threads, n_steps, dt):
    import mujoco
    from mujoco import rollout as mj_rollout

    spec = sj.WormSpec()
    model = mujoco.MjModel.from_xml_string(worm_mjcf(spec, dt, ground=True, integrator="Euler"))
    data = [mujoco.MjData(model) for _ in range(threads)]
    mujoco.mj_forward(model, data[0])
    state_size = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    s0 = np.zeros(state_size)
    mujoco.mj_getState(model, data[0], s0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    init = np.repeat(s0[None], batch, 0)
    mm = sj.WormSpec().muscle_matrix()
    ctrl = wave_torques(n_steps, dt, spec.n_joints, mm, np.linspace(10, 30, batch))
    kwargs = {}
    if threads > 1:
        kwargs["persistent_pool"] = True
    with mj_rollout.Rollout(nthread=threads) as r:
        r.rollout(model, data, init, ctrl[:, :10])  # warm-up
        t0 = time.perf_counter()
        r.rollout(model, data, init, ctrl)
        secs = time.perf_counter() - t0
    return dict(
        engine="mujoco",
        batch=batch,
        dtype="float64",
        mode="forward",
        threads=threads,
        n_steps=n_steps,
        seconds=secs,
        candidate_steps_per_s=batch * n_steps / secs,
        version=mujoco.__version__,
    )


def mjx_forward(batch, n_steps, dt):
    try:
        import mujoco
        from mujoco import mjx
    except ImportError as e:
        return dict(engine="mjx", batch=batch, dtype="float32", mode="forward", threads=None,
                    candidate_steps_per_s=None, note=f"not installed ({e})")
    model = mujoco.MjModel.from_xml_string(worm_mjcf(sj.WormSpec(), dt, ground=True, integrator="Euler"))
    m = mjx.put_model(model)
    d = mjx.put_data(model, mujoco.MjData(model))
    step = jax.jit(jax.vmap(lambda dd: mjx.step(m, dd)))
    ds = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), d)
    t0 = time.perf_counter()
    jax.block_until_ready(step(ds))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(n_steps):
        ds = step(ds)
    jax.block_until_ready(ds)
    secs = time.perf_counter() - t0
    return dict(engine="mjx", batch=batch, dtype="float32", mode="forward", threads=None, n_steps=n_steps,
                seconds=secs, candidate_steps_per_s=batch * n_steps / secs, compile_s=compile_s)


def mjx_forward_limited(batch, n_steps, dt, timeout_s):
    """:func:`mjx_forward` in a subprocess, given up after ``timeout_s`` (MJX's CPU compile of
    this worm did not finish within 8 minutes here; a benchmark must not hang on it)."""
    import subprocess

    code = (f"import json, sys; sys.path.insert(0, {str(pathlib.Path(__file__).parent)!r}); import benchmark; "
            f"print(json.dumps(benchmark.mjx_forward({batch}, {n_steps}, {dt!r})))")
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return dict(engine="mjx", batch=batch, dtype="float32", mode="forward", threads=None, candidate_steps_per_s=None,
                    note=f"did not compile and run {n_steps} steps within {timeout_s:.0f} s")
    if out.returncode != 0:
        return dict(engine="mjx", batch=batch, dtype="float32", mode="forward", threads=None, candidate_steps_per_s=None,
                    note=f"failed: {out.stderr.strip().splitlines()[-1] if out.stderr.strip() else out.returncode}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="batch 4096 float32 + MuJoCo 2 threads, < 2 min")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default="results/benchmark")
    p.add_argument("--steps", type=int, default=None, help="steps per measured rollout")
    p.add_argument("--batches", type=str, default=None, help="comma-separated batch sizes (overrides the mode's)")
    p.add_argument("--impls", type=str, default="vmap,soa,soa-plain",
                   help="comma-separated snakejax implementations: vmap (reference), soa (fast math), soa-plain")
    p.add_argument("--devices", type=int, default=1,
                   help="also run the SoA engine sharded over N host devices (N cores; set before jax starts)")
    p.add_argument("--mjx-timeout", type=float, default=300.0,
                   help="seconds allowed for MJX on CPU to compile and run (full mode; default 300)")
    args = p.parse_args(argv)
    dt = sj.DEFAULT_DT
    n_steps = args.steps or (50 if args.quick else 200)
    results = []
    batches = [4096] if args.quick else [64, 256, 1024, 4096, 16384]
    if args.batches:
        batches = [int(b) for b in args.batches.split(",")]
    dtypes = [jnp.float32] if args.quick else [jnp.float32, jnp.float64]
    impls = args.impls.split(",")
    for dtype in dtypes:
        for b in batches:
            for impl in impls:
                if impl == "vmap":
                    results.append(snakejax_forward(b, dtype, n_steps, dt))
                else:
                    results.append(soa_forward(b, dtype, n_steps, dt, fast_math=impl == "soa"))
                r = results[-1]
                print(f"snakejax[{impl}] {jnp.dtype(dtype).name} batch {b}: {r['candidate_steps_per_s']:.3g} "
                      f"cand-steps/s (compile {r['compile_s']:.1f} s)", file=sys.stderr)
            if "soa" in impls and len(jax.devices()) > 1:
                results.append(soa_sharded_forward(b, dtype, n_steps, dt))
                r = results[-1]
                print(f"snakejax[soa, {r['devices']} devices] {jnp.dtype(dtype).name} batch {b}: "
                      f"{r['candidate_steps_per_s']:.3g} cand-steps/s", file=sys.stderr)
    if "soa" in impls:
        for b in batches:
            results.append(soa_rollout_forward(b, jnp.float32, n_steps, dt))
            print(f"snakejax[soa] objective rollout float32 batch {b}: "
                  f"{results[-1]['candidate_steps_per_s']:.3g} cand-steps/s", file=sys.stderr)
    if "vmap" in impls and not args.quick:
        results += gradient_cost(256, jnp.float32, dt)
    if "soa" in impls:
        results += soa_gradient_cost(64 if args.quick else 1024, jnp.float32, dt)
        print(f"snakejax[soa] reverse/forward: {results[-1]['cost_vs_forward']:.2f}x", file=sys.stderr)
    for threads in [2] if args.quick else [1, 2]:
        results.append(mujoco_rollout(256 if args.quick else 1024, threads, n_steps * 4, dt))
        print(f"mujoco {threads} threads: {results[-1]['candidate_steps_per_s']:.3g} steps/s", file=sys.stderr)
    if not args.quick:
        results.append(mjx_forward_limited(256, 20, dt, args.mjx_timeout))
        print(f"mjx: {results[-1].get('candidate_steps_per_s') or results[-1].get('note')}", file=sys.stderr)
    flops = step_flops(jnp.float32)
    peak = matmul_peak()
    fwd = [r for r in results if r["engine"] == "snakejax" and r["mode"] == "forward" and r["dtype"] == "float32"]
    best = max(fwd, key=lambda r: r["candidate_steps_per_s"])
    mj2 = [r for r in results if r["engine"] == "mujoco" and r["threads"] == 2][0]
    summary = dict(
        flops_per_candidate_step=flops,
        matmul_peak_flops=peak,
        fraction_of_matmul_peak=flops * best["candidate_steps_per_s"] / peak,
        snakejax_vs_mujoco_2threads=best["candidate_steps_per_s"] / mj2["candidate_steps_per_s"],
        best_impl=best.get("impl"),
    )
    for r in fwd:
        r["vs_mujoco_2threads"] = r["candidate_steps_per_s"] / mj2["candidate_steps_per_s"]
        sharded = f"_{r['devices']}devices" if r.get("devices") else ""
        summary[f"{r['impl']}{sharded}_batch{r['batch']}_vs_mujoco_2threads"] = r["vs_mujoco_2threads"]
    for b in batches:
        pair = {r["impl"]: r for r in fwd if r["batch"] == b and not r.get("devices")}
        for other in ("vmap", "soa-plain"):
            if "soa" in pair and other in pair:
                summary[f"soa_vs_{other}_batch{b}"] = (
                    pair["soa"]["candidate_steps_per_s"] / pair[other]["candidate_steps_per_s"]
                )
    if "soa" in impls:
        sf, sb = soa_step_flops(jnp.float32)
        summary["soa_flops_per_candidate_step"] = sf
        summary["soa_bytes_per_candidate_step"] = sb
        best_soa = max((r for r in fwd if r["impl"] in ("soa", "soa-plain")), key=lambda r: r["candidate_steps_per_s"])
        summary["soa_achieved_gflops"] = sf * best_soa["candidate_steps_per_s"] / 1e9
        grad = [r for r in results if r.get("impl") == "soa" and r["mode"] == "reverse_checkpointed"]
        if grad:
            summary["soa_reverse_vs_forward"] = grad[0]["cost_vs_forward"]
    machine = dict(platform=platform.platform(), processor=platform.processor() or platform.machine(),
                   cpus=os.cpu_count(), jax=jax.__version__)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = dict(machine=machine, summary=summary, results=results)
    (out / "benchmark.json").write_text(json.dumps(doc, indent=2))
    lines = ["| engine | impl | mode | dtype | batch | threads | candidate-steps/s | vs forward | vs MuJoCo 2 thr |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        cps = r.get("candidate_steps_per_s")
        cps_s = "n/a" if cps is None else f"{cps:,.0f}"
        ratio = r.get("cost_vs_forward")
        ratio_s = "" if ratio is None else f"{ratio:.2f}x"
        threads = r.get("threads") or ""
        vs = r.get("vs_mujoco_2threads")
        vs_s = "" if vs is None else f"{vs:.2f}x"
        lines.append(
            f"| {r['engine']} | {r.get('impl', '')} | {r['mode']} | {r['dtype']} | {r['batch']} | {threads} | {cps_s} "
            f"| {ratio_s} | {vs_s} |"
        )
    (out / "benchmark.md").write_text("\n".join(lines) + "\n")
    if args.json:
        print(json.dumps(doc))
    else:
        print("\n".join(lines))
        print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
