"""Throughput benchmark: snakejax against MuJoCo (and MJX where installed) on the same CPU.

Measures, in one run so that ratios are meaningful on a shared machine:

* the engine's forward throughput in candidate-steps/s for a batch of worms under open-loop
  travelling-wave torques (a torque array ``(n_steps, nj, B)``, batch last; float32 and
  float64), compile time, peak temporary memory, compiled two ways: ``"impl": "engine"``
  (fast math, :data:`snakejax.physics.algebra.FAST_MATH_OPTIONS`: what ``evaluate`` runs)
  and ``"impl": "engine-plain"`` (plain ``jax.jit``);
* with ``--devices N``: the same batch sharded over N host devices (``"devices": N``; one
  XLA:CPU program runs its loops on one thread, N devices use N cores);
* the objective's own rollout (tent controllers, march/pause gait, roll monitor: what
  ``evaluate`` runs) at each batch (``"mode": "rollout_forward"``);
* the reverse-mode gradient cost of the objective rollout (1 cycle, 0.8 s) relative to its
  value (``"mode": "reverse_checkpointed"``, ``jax.checkpoint`` blocks of ≈ √n steps, batch
  64 quick / 1024; full mode also, at batch 256, ``"reverse"`` storing every step and
  ``"jvp"``, forward mode over the 28 directions);
* MuJoCo (``mujoco.rollout``, Euler integrator, ground contact) with 1 and 2 threads on the
  same worm, dt and controls; MJX on CPU if ``mujoco.mjx`` imports (in a subprocess with a
  time limit, ``--mjx-timeout``);
* XLA's FLOP and byte count per candidate-step and the fraction of the machine's measured
  float32 matmul peak that it represents.

Every record carries ``label`` (``--label``), the engine API found (``"api"``, detected by
:mod:`engine_ab`, whose helpers build the engine rows; ``PYTHONPATH=CHECKOUT python
experiments/benchmark.py --label NAME`` measures the package of another checkout, so two
labelled runs give side-by-side numbers), the CPU model and its vector width (AVX2 / AVX-512
from ``/proc/cpuinfo``), wall seconds (``seconds``) and CPU seconds (``cpu_seconds``,
``time.process_time`` of the timed call, all threads) and the compile time (``compile_s``; for
MuJoCo the model compile ``MjModel.from_xml_string``).

Usage::

    python experiments/benchmark.py [--quick] [--json] [--out results/benchmark] [--label NAME]
        [--impls engine,engine-plain] [--batches 64,1024,4096] [--devices N] [--steps N]

``--quick`` (a few minutes) measures batch 4096 float32 forward (both compiles), the
objective rollout, the gradient ratio, and MuJoCo with 2 threads.  Ratios against MuJoCo
are printed from numbers measured in the same run (the machine may be shared).  ``--json``
prints one JSON object ``{"machine": ..., "summary": ..., "results": [...]}``.
"""

from __future__ import annotations

import json
import os
import pathlib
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


if __name__ == "__main__":
    N_DEVICES = _devices_from_argv(sys.argv[1:])
    if N_DEVICES > 1:
        os.environ["XLA_FLAGS"] = (
            os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={N_DEVICES}"
        ).strip()

import argparse  # noqa: E402

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import common  # noqa: E402
import engine_ab  # noqa: E402
from engine_ab import EngineAPI, cpu_info, package_info  # noqa: E402

import snakejax as sj  # noqa: E402


def wave_torques(n_steps, dt, nj, muscle_map, amplitudes):
    """(B, n_steps, nj) travelling-wave joint torques, one amplitude per candidate (MuJoCo's
    layout; :func:`engine_ab.wave_joint_torques` is the same array batch last)."""
    del nj
    return np.moveaxis(engine_ab.wave_joint_torques(n_steps, dt, muscle_map, amplitudes), -1, 0)


def _timeit(fn, *args, repeats=3):
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def _record(rec: dict, threads=None) -> dict:
    """An :mod:`engine_ab` record in this benchmark's schema (``engine``, ``seconds``, ``cpu_seconds``...)."""
    rec = dict(rec)
    rec.update(engine="snakejax", threads=threads if threads is not None else rec.pop("threads", None),
               seconds=rec.pop("wall_s"), cpu_seconds=rec.pop("cpu_s"))
    return rec


def engine_forward(api, batch, dtype, n_steps, dt, fast_math=True):
    """The engine's step loop over a torque array (``impl`` engine / engine-plain)."""
    return _record(engine_ab.forward(api, batch, dtype, n_steps, dt, fast_math=fast_math, repeats=2))


def engine_sharded_forward(api, batch, dtype, n_steps, dt):
    """:func:`engine_forward` with the batch sharded over all host devices (``--devices N``)."""
    n_dev = len(jax.devices())
    fast = api.fast_math_safe(batch, n_dev)
    rec = engine_ab.forward(api, batch, dtype, n_steps, dt, fast_math=fast, repeats=2, n_devices=n_dev)
    return _record(rec, threads=n_dev)


def engine_rollout_forward(api, batch, dtype, n_steps, dt):
    """The objective's own rollout for ``batch`` random controllers (what ``evaluate`` runs)."""
    return _record(engine_ab.rollout_forward(api, batch, dtype, n_steps, dt, repeats=2))


def engine_gradient_cost(api, batch, dtype, dt, modes=("reverse_checkpointed",)):
    """Gradient programs of the objective rollout vs its value (``cost_vs_forward``)."""
    recs = engine_ab.gradient_cost(api, batch, dtype, dt, repeats=2, modes=modes)
    out = []
    for r in recs:
        r = _record(r)
        r["mode"] = "rollout_forward" if r["mode"] == "rollout_value" else r["mode"]
        r["cost_vs_forward"] = r.pop("cost_vs_value", 1.0)
        out.append(r)
    return out


def kernel_rollout(batch, dtype, n_steps, dt, threads, mode="forward"):
    """The fused CPU kernel (:mod:`snakejax.kernel`) on the objective's own rollout (random
    controllers, default gait): ``mode="forward"`` the rollout kernel, ``"reverse"`` the
    value-and-gradient kernel (:func:`snakejax.engine.gradients.kernel_pair`: blocks of
    :data:`~snakejax.engine.gradients.KERNEL_CHECKPOINT` steps or none, each step re-linearised).
    Called directly (no XLA dispatch); best of 3 after a warm-up call.  Reverse rows also
    record ``tape_mib_full_horizon``: the per-thread buffers (:meth:`Kernel.tape_bytes`) one
    thread holds over the original's whole horizon (3 march/pause cycles); a call holds that
    once per thread, whatever the batch."""
    from snakejax.engine import fused, gradients
    from snakejax.kernel import build

    layout = sj.ControllerLayout()
    config = sj.ObjectiveConfig()
    f = jnp.dtype(dtype)
    thetas = np.asarray(layout.sample(jax.random.PRNGKey(0), (batch,)), f)
    t0 = time.perf_counter()
    pair = gradients.kernel_pair(sj.WormSpec(), layout, config, f, sj.Plane(0.0), sj.ContactParams(), dt, n_steps)
    extra = {}
    if mode == "forward":
        kern, runs, work = pair.value_kernel, n_steps, n_steps
    else:
        k = pair.checkpoint_every or 1  # None: one step per runtime count
        kern = pair.grad_kernel
        runs = -(-n_steps // k)
        work = runs * k
    build_s = time.perf_counter() - t0
    args = fused.kernel_lanes(thetas, thetas.dtype)
    shared = [np.asarray(x) for x in pair.shared]
    if mode == "reverse":  # exact: the kernel's own list of per-thread buffers
        full = -(-sj.horizon_steps(config, dt) // k)
        extra = dict(tape_mib_full_horizon=kern.tape_bytes(full) / 2**20, full_horizon_steps=full * k,
                     checkpoint_every=pair.checkpoint_every)
    _, wall, cpu = common.time_kernel(kern, args, shared, runs, threads)
    return dict(engine="kernel", impl="kernel", mode=mode, dtype=f.name, batch=batch, threads=threads, n_steps=work,
                seconds=wall, cpu_seconds=cpu, candidate_steps_per_s=batch * work / wall,
                candidate_steps_per_cpu_s=batch * work / cpu, compile_s=build_s, lanes=kern.lanes,
                isa=build.vector_isa(), **extra)


def matmul_peak():
    n = 2048
    a = jnp.ones((n, n), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    secs = _timeit(f, a, repeats=3)
    return 2 * n**3 / secs


def mujoco_rollout(api, batch, threads, n_steps, dt):
    import mujoco
    from mujoco import rollout as mj_rollout

    spec = sj.WormSpec()
    t0 = time.perf_counter()
    model = mujoco.MjModel.from_xml_string(api.worm_mjcf(spec, dt, ground=True, integrator="Euler"))
    compile_s = time.perf_counter() - t0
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
        t0, c0 = time.perf_counter(), time.process_time()
        r.rollout(model, data, init, ctrl)
        secs, cpu = time.perf_counter() - t0, time.process_time() - c0
    return dict(
        engine="mujoco",
        batch=batch,
        dtype="float64",
        mode="forward",
        threads=threads,
        n_steps=n_steps,
        seconds=secs,
        cpu_seconds=cpu,
        candidate_steps_per_s=batch * n_steps / secs,
        candidate_steps_per_cpu_s=batch * n_steps / cpu if cpu > 0 else None,
        compile_s=compile_s,
        version=mujoco.__version__,
    )


def mjx_forward(batch, n_steps, dt):
    try:
        import mujoco
        from mujoco import mjx
    except ImportError as e:
        return dict(engine="mjx", batch=batch, dtype="float32", mode="forward", threads=None,
                    candidate_steps_per_s=None, note=f"not installed ({e})")
    model = mujoco.MjModel.from_xml_string(EngineAPI().worm_mjcf(sj.WormSpec(), dt, ground=True, integrator="Euler"))
    m = mjx.put_model(model)
    d = mjx.put_data(model, mujoco.MjData(model))
    step = jax.jit(jax.vmap(lambda dd: mjx.step(m, dd)))
    ds = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), d)
    t0 = time.perf_counter()
    jax.block_until_ready(step(ds))
    compile_s = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n_steps):
        ds = step(ds)
    jax.block_until_ready(ds)
    secs, cpu = time.perf_counter() - t0, time.process_time() - c0
    return dict(engine="mjx", batch=batch, dtype="float32", mode="forward", threads=None, n_steps=n_steps,
                seconds=secs, cpu_seconds=cpu, candidate_steps_per_s=batch * n_steps / secs, compile_s=compile_s)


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


def _line(r, what):
    cps = r.get("candidate_steps_per_s")
    cpu = r.get("candidate_steps_per_cpu_s")
    tail = f" (compile {r['compile_s']:.1f} s)" if r.get("compile_s") is not None else ""
    cpu_s = f", {cpu:.3g} per CPU-s" if cpu else ""
    print(f"{what}: {'n/a' if cps is None else f'{cps:.3g}'} cand-steps/s{cpu_s}{tail}", file=sys.stderr)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="batch 4096: the JAX engine in float32, the kernel in float32 and float64, gradient ratios, MuJoCo 2 threads")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default="results/benchmark")
    p.add_argument("--label", default="", help="stored in every record (e.g. before / after a change)")
    p.add_argument("--steps", type=int, default=None, help="steps per measured rollout")
    p.add_argument("--batches", type=str, default=None, help="comma-separated batch sizes (overrides the mode's)")
    p.add_argument("--impls", type=str, default="engine,engine-plain",
                   help="comma-separated: engine (fast math), engine-plain")
    p.add_argument("--devices", type=int, default=1,
                   help="also run the engine sharded over N host devices (N cores; set before jax starts)")
    p.add_argument("--no-gradient", action="store_true", help="skip the gradient-cost rows (their compile is slow)")
    p.add_argument("--no-mujoco", action="store_true", help="skip the MuJoCo and MJX rows")
    p.add_argument("--no-kernel", action="store_true", help="skip the fused-kernel rows")
    p.add_argument("--mjx-timeout", type=float, default=300.0,
                   help="seconds allowed for MJX on CPU to compile and run (full mode; default 300)")
    args = p.parse_args(argv)
    impls = engine_ab.parse_impls(args.impls)
    api = EngineAPI()
    dt = float(sj.DEFAULT_DT)
    n_steps = args.steps or (50 if args.quick else 200)
    results = []
    batches = [4096] if args.quick else [64, 256, 1024, 4096, 16384]
    if args.batches:
        batches = [int(b) for b in args.batches.split(",")]
    dtypes = [jnp.float32] if args.quick else [jnp.float32, jnp.float64]
    for dtype in dtypes:
        name = jnp.dtype(dtype).name
        for b in batches:
            for impl in impls:
                results.append(engine_forward(api, b, dtype, n_steps, dt, fast_math=impl == "engine"))
                _line(results[-1], f"snakejax[{impl}] {name} batch {b}")
            if "engine" in impls and len(jax.devices()) > 1:
                results.append(engine_sharded_forward(api, b, dtype, n_steps, dt))
                _line(results[-1], f"snakejax[engine, {results[-1]['devices']} devices] {name} batch {b}")
    if "engine" in impls:
        for b in batches:
            results.append(engine_rollout_forward(api, b, jnp.float32, n_steps, dt))
            _line(results[-1], f"snakejax[{results[-1]['impl']}] objective rollout float32 batch {b}")
    if "engine" in impls and not args.no_gradient:
        # (batch, modes): the checkpointed reverse pass at a production batch; full mode also the
        # pass storing every step and forward mode at batch 256 (their memory grows with B).
        plan = [(64, ("reverse_checkpointed",))] if args.quick else [(1024, ("reverse_checkpointed",)),
                                                                   (256, ("reverse", "jvp"))]
        for gb, modes in plan:
            results += engine_gradient_cost(api, gb, jnp.float32, dt, modes=modes)
            for r in results[-len(modes):]:
                print(f"snakejax[{r['impl']}] {r['mode']} / forward, batch {gb}: {r['cost_vs_forward']:.2f}x "
                      f"(compile {r['compile_s']:.1f} s)", file=sys.stderr)
    if not args.no_kernel:
        from snakejax.kernel import build as kbuild

        if kbuild.enabled() and kbuild.compiler():
            kb = [4096] if args.quick else sorted({1024, 4096} | set(batches) - {16384})
            for dtype in [jnp.float32, jnp.float64]:  # both in every mode: the kernel's f64 build is quick
                for b in kb:
                    for threads in (1, 2):
                        results.append(kernel_rollout(b, dtype, n_steps * 10, dt, threads))
                        _line(results[-1], f"kernel forward {jnp.dtype(dtype).name} batch {b} {threads} threads")
            if not args.no_gradient:
                for threads in (1, 2):
                    gb = 4096  # the forward rows' batch: the ratio is per candidate-step of one batch
                    results.append(kernel_rollout(gb, jnp.float32, n_steps * 10, dt, threads, mode="reverse"))
                    fwd_k = [r for r in results if r["engine"] == "kernel" and r["mode"] == "forward"
                             and r["threads"] == threads and r["dtype"] == "float32"]
                    ref = min(fwd_k, key=lambda r: abs(r["batch"] - gb))
                    results[-1]["cost_vs_forward"] = ref["candidate_steps_per_s"] / results[-1]["candidate_steps_per_s"]
                    _line(results[-1], f"kernel value-and-gradient float32 batch {gb} {threads} threads")
    if not args.no_mujoco:
        for threads in [2] if args.quick else [1, 2]:
            results.append(mujoco_rollout(api, 256 if args.quick else 1024, threads, n_steps * 4, dt))
            _line(results[-1], f"mujoco {threads} threads")
        if not args.quick:
            results.append(mjx_forward_limited(256, 20, dt, args.mjx_timeout))
            print(f"mjx: {results[-1].get('candidate_steps_per_s') or results[-1].get('note')}", file=sys.stderr)
    cpu = cpu_info()
    for r in results:
        r.setdefault("label", args.label)
        r.setdefault("api", api.name)
        r.update(cpu_model=cpu["cpu_model"], vector_width=cpu["vector_width"])
        r.setdefault("cpu_seconds", None)
        r.setdefault("compile_s", None)
    flops, bytes_ = engine_ab.step_cost_analysis(api, jnp.float32)
    peak = matmul_peak()
    fwd = [r for r in results if r["engine"] == "snakejax" and r["mode"] == "forward" and r["dtype"] == "float32"]
    mj2 = [r for r in results if r["engine"] == "mujoco" and r["threads"] == 2]
    summary = dict(label=args.label, api=api.name, flops_per_candidate_step=flops, bytes_per_candidate_step=bytes_,
                   matmul_peak_flops=peak)
    if fwd:
        best = max(fwd, key=lambda r: r["candidate_steps_per_s"])
        summary.update(best_impl=best["impl"], best_candidate_steps_per_s=best["candidate_steps_per_s"],
                       fraction_of_matmul_peak=flops * best["candidate_steps_per_s"] / peak,
                       achieved_gflops=flops * best["candidate_steps_per_s"] / 1e9)
        if mj2:
            summary["snakejax_vs_mujoco_2threads"] = best["candidate_steps_per_s"] / mj2[0]["candidate_steps_per_s"]
            for r in fwd:
                r["vs_mujoco_2threads"] = r["candidate_steps_per_s"] / mj2[0]["candidate_steps_per_s"]
                sharded = f"_{r['devices']}devices" if r.get("devices", 1) > 1 else ""
                summary[f"{r['impl']}{sharded}_batch{r['batch']}_vs_mujoco_2threads"] = r["vs_mujoco_2threads"]
    for b in batches:
        pair = {r["impl"]: r for r in fwd if r["batch"] == b and r.get("devices", 1) == 1}
        if "engine" in pair and "engine-plain" in pair:
            summary[f"fast_math_speedup_batch{b}"] = (
                pair["engine"]["candidate_steps_per_s"] / pair["engine-plain"]["candidate_steps_per_s"]
            )
    kfwd = [r for r in results if r["engine"] == "kernel" and r["mode"] == "forward" and r["dtype"] == "float32"]
    if kfwd:
        best = max(kfwd, key=lambda r: r["candidate_steps_per_s"])
        summary.update(kernel_best_candidate_steps_per_s=best["candidate_steps_per_s"],
                       kernel_best_per_cpu_s=best["candidate_steps_per_cpu_s"], kernel_best_threads=best["threads"])
        jax_roll = [r for r in results if r["engine"] == "snakejax" and r["mode"] == "rollout_forward"
                    and r["batch"] == best["batch"]]
        if jax_roll:
            summary["kernel_vs_jax_rollout"] = best["candidate_steps_per_s"] / jax_roll[0]["candidate_steps_per_s"]
        if mj2:
            summary["kernel_vs_mujoco_2threads"] = best["candidate_steps_per_s"] / mj2[0]["candidate_steps_per_s"]
            for r in kfwd:
                r["vs_mujoco_2threads"] = r["candidate_steps_per_s"] / mj2[0]["candidate_steps_per_s"]
    krev = [r for r in results if r["engine"] == "kernel" and r["mode"] == "reverse"]
    if krev:
        summary["kernel_reverse_vs_forward"] = {str(r["threads"]): r["cost_vs_forward"] for r in krev}
        summary["kernel_reverse_tape_mib_full_horizon"] = krev[0]["tape_mib_full_horizon"]
    grad = [r for r in results if r["engine"] == "snakejax" and r["mode"] == "reverse_checkpointed"]
    if grad:
        summary["reverse_vs_forward"] = grad[0]["cost_vs_forward"]
    machine = dict(engine_ab.machine(), **package_info(), label=args.label, api=api.name)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = dict(machine=machine, summary=summary, results=results)
    (out / "benchmark.json").write_text(json.dumps(doc, indent=2))
    lines = [
        f"{args.label + ': ' if args.label else ''}api {api.name}, {machine['cpu_model']} ({machine['vector_width']}), "
        f"{machine['cores_available']} cores, jax {machine['jax']}",
        "",
        "| engine | impl | mode | dtype | batch | threads | candidate-steps/s | per CPU-s | compile s | vs forward "
        "| vs MuJoCo 2 thr |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        cps = r.get("candidate_steps_per_s")
        cps_s = "n/a" if cps is None else f"{cps:,.0f}"
        cpu_r = r.get("candidate_steps_per_cpu_s")
        cpu_s = "" if cpu_r is None else f"{cpu_r:,.0f}"
        comp = r.get("compile_s")
        comp_s = "" if comp is None else f"{comp:.1f}"
        ratio = r.get("cost_vs_forward")
        ratio_s = "" if ratio is None else f"{ratio:.2f}x"
        threads = r.get("threads") or ""
        vs = r.get("vs_mujoco_2threads")
        vs_s = "" if vs is None else f"{vs:.2f}x"
        lines.append(
            f"| {r['engine']} | {r.get('impl', '')} | {r['mode']} | {r['dtype']} | {r['batch']} | {threads} | {cps_s} "
            f"| {cpu_s} | {comp_s} | {ratio_s} | {vs_s} |"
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
