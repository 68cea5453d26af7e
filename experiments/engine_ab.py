"""A/B measurement of the batch-last engine of whichever snakejax is importable.

    python experiments/engine_ab.py --label NAME [--batches 64,1024,4096] [--steps 200]
        [--repeats 3] [--impls engine,engine-plain] [--grad-batch 64] [--grad-steps N]
        [--dtype float32] [--out results/engine_ab.jsonl]

    # the same measurement on the package of another checkout at CHECKOUT (run from outside
    # this repository, REPO, so that PYTHONPATH decides), into the same file:
    cd /tmp && PYTHONPATH=CHECKOUT REPO/.venv/bin/python REPO/experiments/engine_ab.py
        --label OTHER --out REPO/results/engine_ab.jsonl

``PYTHONPATH`` picks the package measured, so two runs with two labels compare the engines of
two checkouts on one machine.  :class:`EngineAPI` finds the imported package's engine entry
points (here :func:`snakejax.simulate` on a ``State`` of batch shape (B,), the objective
:func:`snakejax.rollout` on ``theta`` (B, P), compiled with
:func:`snakejax.physics.algebra.jit`); the record's ``api`` names the interface it found,
and it measures, on the same workload for every package:

* ``mode="forward"``: the step loop over a torque array ``(n_steps, nj, B)`` (the travelling
  wave of :func:`wave_torques`, one amplitude per candidate), batch last, at each batch:
  candidate-steps per wall second and per CPU second (``time.process_time``, all threads of
  this process), for the fast-math compile (``impl="engine"``, what ``evaluate`` runs) and
  optionally the plain one (``impl="engine-plain"``);
* ``mode="rollout_value"`` / ``mode="reverse_checkpointed"``: the objective rollout (tent
  controllers, smooth march/pause gait, roll monitor, ``checkpoint_every ≈ √n``) on a small
  batch over a short horizon, its ``sum(surrogate)`` and its reverse-mode value-and-gradient;
  the latter's record carries ``cost_vs_value`` (the gradient's cost in forward passes);
* for every program its compile time (``lower().compile()``, wall and CPU).

Each record is one JSON line appended to ``--out`` (and printed), with ``label``, ``api``, the
package's path and git commit, the CPU model, its vector width (AVX-512 / AVX2 from
``/proc/cpuinfo`` flags), the cores available and the jax version.  Wall and CPU times are
the best of ``--repeats`` timed calls after one warm-up call (the CPU time is that call's).
:mod:`benchmark` (``experiments/benchmark.py``) builds its engine rows on the helpers here,
so it measures another checkout the same way.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import platform
import subprocess
import sys
import time

PERIOD = 0.7
PHASE = 1.2
IMPLS = ("engine", "engine-plain")
ALIASES = {"soa": "engine", "soa-plain": "engine-plain"}
"""Implementation names of the two-engine benchmark, still accepted."""


# --------------------------------------------------------------------------- the machine


def cpu_info() -> dict:
    """CPU model and SIMD width from ``/proc/cpuinfo`` (empty strings where unreadable)."""
    model, flags = "", set()
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            key, _, val = line.partition(":")
            key = key.strip()
            if key == "model name" and not model:
                model = val.strip()
            elif key == "flags" and not flags:
                flags = set(val.split())
    except OSError:
        pass
    if "avx512f" in flags:
        width = "AVX-512"
    elif "avx2" in flags:
        width = "AVX2"
    elif "avx" in flags:
        width = "AVX"
    elif flags:
        width = "SSE"
    else:
        width = ""
    return dict(cpu_model=model or platform.processor() or platform.machine(), vector_width=width)


def machine() -> dict:
    import jax

    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count()
    return dict(
        **cpu_info(),
        cpus=os.cpu_count(),
        cores_available=cores,
        platform=platform.platform(),
        python=platform.python_version(),
        jax=jax.__version__,
        backend=jax.default_backend(),
        devices=len(jax.devices()),
    )


def package_info() -> dict:
    """Where the imported snakejax lives and, if it is a git checkout, its commit."""
    import snakejax

    path = pathlib.Path(snakejax.__file__).resolve().parent
    commit = ""
    try:
        commit = subprocess.run(
            ["git", "-C", str(path), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return dict(package=str(path), commit=commit)


# --------------------------------------------------------------------------- the two APIs


class EngineAPI:
    """The batch-last engine of whichever snakejax is imported, behind one interface.

    Attributes:
        name: ``"soa"`` (``snakejax.soa`` / ``snakejax.physics.soa``: the SoA engine beside a
            vmapped reference) or ``"engine"`` (one engine, ``snakejax.simulate``).
    """

    def __init__(self):
        import snakejax as sj

        self.sj = sj
        soa = getattr(sj, "soa", None)
        if soa is None:
            try:
                import snakejax.soa as soa
            except ImportError:
                soa = None
        self.soa = soa
        if soa is not None:
            self.name = "soa"
            self.algebra = soa
        else:
            from snakejax.physics import algebra

            self.name = "engine"
            self.algebra = algebra
        self.FAST_MATH_OPTIONS = self.algebra.FAST_MATH_OPTIONS

    def jit(self, fn, fast_math: bool = True, **kw):
        return self.algebra.jit(fn, fast_math=fast_math, **kw)

    def fast_math_safe(self, batch: int, n_devices: int = 1) -> bool:
        return bool(self.algebra.fast_math_safe(batch, n_devices))

    def batch_state(self, state, batch: int):
        """One worm's state in ``batch`` lanes, batch last (``SoAState`` or ``State`` (B,))."""
        if self.soa is not None:
            return self.soa.broadcast_soa(state, batch)
        return self.sj.broadcast_state(state, (batch,))

    def simulate(self, system, state, program, dt, n_steps: int, **kw):
        if self.soa is not None:
            return self.soa.simulate_soa(system, state, program, dt, n_steps, **kw)
        return self.sj.simulate(system, state, program, dt, n_steps, **kw)

    def step(self, system, state, tau, dt):
        if self.soa is not None:
            return self.soa.step(system, state, tau, dt)
        return self.sj.step(system, state, tau, dt)

    def rollout(self, system, thetas, dt, n_steps: int, **kw):
        """The objective for a batch ``thetas`` (B, P): an ``Outcome`` with (B,) leaves."""
        if self.soa is not None:
            return self.soa.rollout_soa(system, thetas, dt, n_steps, **kw)
        return self.sj.rollout(system, thetas, dt, n_steps, **kw)

    def worm_mjcf(self, *args, **kw):
        try:
            from snakejax.model.mjcf import worm_mjcf
        except ImportError:
            from snakejax.mjcf import worm_mjcf
        return worm_mjcf(*args, **kw)


# --------------------------------------------------------------------------- workloads


def wave_joint_torques(n_steps: int, dt: float, muscle_map, amplitudes):
    """Travelling-wave joint torques ``(n_steps, nj, B)`` (batch last), one amplitude per
    candidate: muscle k gets ``a · sin(2π t / 0.7 − 1.2 k)``, mapped by ``muscle_map`` (nj, nm)."""
    import numpy as np

    mm = np.asarray(muscle_map, float)
    t = np.arange(n_steps) * dt
    lag = np.arange(mm.shape[1]) * PHASE
    muscles = np.sin(2 * np.pi * t[:, None] / PERIOD - lag[None])  # (n, nm)
    joints = muscles @ mm.T  # (n, nj)
    return joints[:, :, None] * np.asarray(amplitudes, float)[None, None, :]


def short_objective():
    """1 cycle of a 0.5-s march and at most 0.3 s of PD pause, smooth switching (≈ 400 steps)."""
    import snakejax as sj

    return sj.ObjectiveConfig(
        gait=sj.GaitConfig(march_time=0.5, max_pause=0.3, pause="pd", switching="smooth"), n_cycles=1
    )


def timed(fn, args, work: int, repeats: int = 3) -> dict:
    """Compile ``fn`` (a jitted function) ahead of time on ``args``, call it once, then time
    ``repeats`` calls: the best wall time and that call's CPU time (whole process).

    ``work``: candidate-steps per call (for the rates)."""
    import jax

    w0, c0 = time.perf_counter(), time.process_time()
    compiled = fn.lower(*args).compile()
    compile_s, compile_cpu_s = time.perf_counter() - w0, time.process_time() - c0
    jax.block_until_ready(compiled(*args))
    best = None
    walls = []
    for _ in range(max(1, repeats)):
        w0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(*args))
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        walls.append(wall)
        if best is None or wall < best[0]:
            best = (wall, cpu)
    wall, cpu = best
    mem = compiled.memory_analysis()
    return dict(
        wall_s=wall,
        cpu_s=cpu,
        median_wall_s=sorted(walls)[len(walls) // 2],
        repeats=len(walls),
        candidate_steps_per_s=work / wall,
        candidate_steps_per_cpu_s=work / cpu if cpu > 0 else None,
        cpu_per_wall=cpu / wall,
        compile_s=compile_s,
        compile_cpu_s=compile_cpu_s,
        temp_bytes=getattr(mem, "temp_size_in_bytes", None) if mem is not None else None,
    )


def forward_program(api: EngineAPI, batch: int, dtype, n_steps: int, dt: float, n_devices: int = 1):
    """``(fn, args)``: the engine's step loop over a torque array (n_steps, nj, B); ``fn``
    returns the final positions.  With ``n_devices > 1`` the batch is sharded over the
    host devices (``snakejax.sharding.shard_batch``)."""
    import jax.numpy as jnp
    import numpy as np

    sj = api.sj
    system = sj.make_system(dtype=dtype)
    s0 = api.batch_state(sj.initial_state(system), batch)
    tau = jnp.asarray(wave_joint_torques(n_steps, dt, system.muscle_map, np.linspace(10, 30, batch)), dtype)
    if n_devices > 1:
        (s0, tau), _ = sj.sharding.shard_batch((s0, tau))

    def run(s, tau):
        return api.simulate(system, s, tau, dt, n_steps).final.pos

    return run, (s0, tau)


def forward(api: EngineAPI, batch: int, dtype, n_steps: int, dt: float, fast_math: bool = True, repeats: int = 3,
            n_devices: int = 1) -> dict:
    """Forward throughput record (``mode="forward"``)."""
    import jax.numpy as jnp

    fn, args = forward_program(api, batch, dtype, n_steps, dt, n_devices)
    rec = timed(api.jit(fn, fast_math=fast_math), args, batch * n_steps, repeats)
    return dict(mode="forward", impl="engine" if fast_math else "engine-plain", fast_math=fast_math, batch=batch,
                n_steps=n_steps, dtype=jnp.dtype(dtype).name, devices=n_devices, **rec)


def rollout_forward(api: EngineAPI, batch: int, dtype, n_steps: int, dt: float, repeats: int = 3) -> dict:
    """The objective's own rollout (default gait, random controllers) at ``batch``: what
    ``evaluate`` runs (``mode="rollout_forward"``, fast math where lane-safe)."""
    import jax
    import jax.numpy as jnp

    sj = api.sj
    system = sj.make_system(dtype=dtype)
    layout = sj.ControllerLayout()
    thetas = jnp.asarray(layout.sample(jax.random.PRNGKey(0), (batch,), dtype=dtype), dtype)
    fast = api.fast_math_safe(batch)
    fn = api.jit(lambda th: api.rollout(system, th, dt, n_steps, layout=layout).distance, fast_math=fast)
    rec = timed(fn, (thetas,), batch * n_steps, repeats)
    return dict(mode="rollout_forward", impl="engine" if fast else "engine-plain", fast_math=fast, batch=batch,
                n_steps=n_steps, dtype=jnp.dtype(dtype).name, **rec)


GRADIENT_MODES = ("reverse_checkpointed", "reverse", "jvp")


def gradient_cost(api: EngineAPI, batch: int, dtype, dt: float, n_steps: int | None = None,
                  repeats: int = 3, modes=("reverse_checkpointed",)) -> list[dict]:
    """The objective rollout's ``sum(surrogate)`` (``mode="rollout_value"``) and gradient
    programs for ``batch`` copies of lee2009 over :func:`short_objective`, each record with
    ``cost_vs_value`` (its wall time in value programs):

    * ``"reverse_checkpointed"``: ``jax.value_and_grad`` with ``checkpoint_every ≈ √n``;
    * ``"reverse"``: the same storing every step;
    * ``"jvp"``: forward mode, one ``jax.jvp`` per parameter (vmapped over the 28 directions).
    """
    import jax
    import jax.numpy as jnp
    import numpy as np

    for m in modes:
        if m not in GRADIENT_MODES:
            raise ValueError(f"unknown gradient mode {m!r}; choose from {GRADIENT_MODES}")
    sj = api.sj
    cfg = short_objective()
    n = n_steps or int(math.ceil(cfg.max_time / dt)) + 4
    k = max(1, math.isqrt(n))
    n = -(-n // k) * k
    system = sj.make_system(dtype=dtype)
    layout = sj.ControllerLayout()
    thetas = jnp.asarray(np.repeat(np.asarray(sj.lee2009())[None], batch, 0), dtype)
    fast = api.fast_math_safe(batch)

    def surrogate(th, ck):
        return api.rollout(system, th, dt, n, layout=layout, config=cfg, checkpoint_every=ck).surrogate

    def f(th):
        return jnp.sum(surrogate(th, k))

    def jvp_all(th):
        eye = jnp.eye(th.shape[-1], dtype=th.dtype)
        return jax.vmap(lambda e: jax.jvp(lambda x: surrogate(x, None), (th,), (jnp.broadcast_to(e, th.shape),))[1])(eye)

    programs = {
        "reverse_checkpointed": jax.value_and_grad(f),
        "reverse": jax.value_and_grad(lambda th: jnp.sum(surrogate(th, None))),
        "jvp": jvp_all,
    }
    base = dict(impl="engine" if fast else "engine-plain", fast_math=fast, batch=batch, n_steps=n,
                dtype=jnp.dtype(dtype).name)
    value = dict(mode="rollout_value", checkpoint_every=k, **base,
                 **timed(api.jit(f, fast_math=fast), (thetas,), batch * n, repeats))
    value["cost_vs_value"] = 1.0
    out = [value]
    for m in modes:
        rec = dict(mode=m, checkpoint_every=k if m == "reverse_checkpointed" else None, **base,
                   **timed(api.jit(programs[m], fast_math=fast), (thetas,), batch * n, repeats))
        rec["cost_vs_value"] = rec["wall_s"] / value["wall_s"]
        rec["cpu_cost_vs_value"] = rec["cpu_s"] / value["cpu_s"] if value["cpu_s"] > 0 else None
        out.append(rec)
    return out


def step_cost_analysis(api: EngineAPI, dtype, batch: int = 4096) -> tuple[float, float]:
    """XLA's FLOP and bytes-accessed estimate for one step, per candidate."""
    import jax.numpy as jnp

    sj = api.sj
    system = sj.make_system(dtype=dtype)
    s0 = api.batch_state(sj.initial_state(system), batch)
    nj = system.spec.n_joints
    fn = api.jit(lambda s: api.step(system, s, jnp.zeros((nj, batch), dtype), 2e-3))
    ca = fn.lower(s0).compile().cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return float(ca.get("flops", float("nan"))) / batch, float(ca.get("bytes accessed", float("nan"))) / batch


def parse_impls(text: str, allowed=IMPLS) -> list[str]:
    """Comma-separated implementation names (old names ``soa`` / ``soa-plain`` accepted)."""
    out = []
    for name in (x.strip() for x in text.split(",") if x.strip()):
        name = ALIASES.get(name, name)
        if name not in allowed:
            raise SystemExit(f"--impls: unknown implementation {name!r}; choose from {', '.join(allowed)} "
                             f"(or the old names {', '.join(ALIASES)})")
        if name not in out:
            out.append(name)
    return out


# --------------------------------------------------------------------------- entry point


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--label", default="", help="stored in every record (e.g. before / after)")
    p.add_argument("--batches", default="64,1024,4096", help="forward batches (default 64,1024,4096)")
    p.add_argument("--steps", type=int, default=200, help="steps per forward call (default 200)")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per program, best kept (default 3)")
    p.add_argument("--impls", default="engine", help="engine (fast math), engine-plain; comma-separated")
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    p.add_argument("--grad-batch", type=int, default=64, help="batch of the gradient cost (default 64; 0: skip)")
    p.add_argument("--grad-steps", type=int, default=None,
                   help="steps of the gradient cost (default: the 1-cycle 0.8-s objective, ≈ 400)")
    p.add_argument("--out", default="results/engine_ab.jsonl", help="JSON-lines file, appended to")
    args = p.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",") if b.strip()]
    if not batches or min(batches) < 1 or args.steps < 1 or args.repeats < 1:
        p.error("--batches, --steps and --repeats must be positive")
    impls = parse_impls(args.impls)

    import jax

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    api = EngineAPI()
    dtype = jnp.dtype(args.dtype)
    dt = float(api.sj.DEFAULT_DT)
    common = dict(label=args.label, api=api.name, **package_info(), **machine())
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)

    def emit(rec):
        rec = dict(common, **rec)
        line = json.dumps(rec)
        with open(out, "a") as fh:
            fh.write(line + "\n")
        print(line, flush=True)
        return rec

    print(f"# {args.label or '(no label)'}: api {api.name}, {common['package']} @ {common['commit'] or '?'}, "
          f"{common['cpu_model']} ({common['vector_width']}), {common['cores_available']} cores", file=sys.stderr)
    for b in batches:
        for impl in impls:
            r = emit(forward(api, b, dtype, args.steps, dt, fast_math=impl == "engine", repeats=args.repeats))
            print(f"  forward {impl:12s} B={b:5d}: {r['candidate_steps_per_s']:12,.0f} cand-steps/wall-s "
                  f"{r['candidate_steps_per_cpu_s'] or float('nan'):12,.0f} /cpu-s  compile {r['compile_s']:.1f} s",
                  file=sys.stderr)
    if args.grad_batch > 0:
        value, grad = gradient_cost(api, args.grad_batch, dtype, dt, args.grad_steps, args.repeats)
        emit(value)
        grad = emit(grad)
        print(f"  reverse-mode (checkpointed) value+grad / value (B={args.grad_batch}, {grad['n_steps']} steps): "
              f"{grad['cost_vs_value']:.2f}x wall, compile {value['compile_s']:.1f} s + {grad['compile_s']:.1f} s",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
