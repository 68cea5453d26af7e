"""Where an engine step's time goes: a per-kernel profile of XLA:CPU's compiled rollout.

    python experiments/profile_step.py [--batch 4096] [--steps 20] [--plain] [--no-barriers] [--top 25] [--json]

Compiles the benchmark's workload (:func:`engine_ab.forward_program`: the default worm under
travelling-wave torques, a torque array ``(n_steps, nj, B)``, batch last) with XLA's
per-thunk trace events on, runs it once under
:func:`jax.profiler.trace`, and reads the Perfetto trace back.  Prints, per simulated step:
the number of kernels (thunks) XLA:CPU executes, their summed time (both cores' threads
together, so more than wall time), a breakdown by the shape of what each kernel writes —
per contact point ``(nb, P, B)``, per body ``(nb, B)``, per candidate ``(B,)`` or ``(k, B)``
— plus conditionals (the materialisation barriers of :func:`snakejax.physics.algebra.barrier`)
and copies, and the ``--top`` most expensive kernels with their HLO output shapes.

``--plain`` profiles the program compiled without :data:`snakejax.physics.algebra.FAST_MATH_OPTIONS`;
``--no-barriers`` traces it with :data:`snakejax.physics.algebra.BARRIERS` off (XLA fuses
freely, no materialisation conditionals).
This is the evidence behind the Performance section of the README: at B = 4096 the step is a
thousand-odd small kernels, each streaming its operands from memory.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import pathlib
import re
import sys
import tempfile
import time


def _shape_class(shape: str, batch: int) -> str:
    dims = re.findall(r"\[([\d,]*)\]", shape)
    if not dims:
        return "other"
    d = [int(x) for x in dims[0].split(",") if x]
    if len(d) >= 3 and d[-1] == batch:
        return "per contact point (nb, P, B) and (3, nb, P, B)"
    if len(d) == 2 and d[-1] == batch and d[0] == 10:
        return "per body (nb, B)"
    if d and d[-1] == batch:
        return "per candidate (B,) and (k, B)"
    return "other"


def profile(batch: int, n_steps: int, fast_math: bool, top: int, barriers: bool = True) -> dict:
    import jax
    import jax.numpy as jnp

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    from engine_ab import EngineAPI, forward_program

    api = EngineAPI()
    dtype = jnp.float32
    fn, args = forward_program(api, batch, dtype, n_steps, 2e-3)
    opts = {"xla_cpu_enable_xprof_traceme": True}
    if fast_math:
        opts.update(api.FAST_MATH_OPTIONS)
    flag = "BARRIERS" if api.name == "engine" else "_BARRIERS"
    saved = getattr(api.algebra, flag)
    setattr(api.algebra, flag, barriers)  # read at trace time
    try:
        compiled = jax.jit(fn, compiler_options=opts).lower(*args).compile()
    finally:
        setattr(api.algebra, flag, saved)
    jax.block_until_ready(compiled(*args))
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    wall = time.perf_counter() - t0
    hlo = compiled.as_text()
    with tempfile.TemporaryDirectory() as tmp:
        with jax.profiler.trace(tmp, create_perfetto_trace=True):
            jax.block_until_ready(compiled(*args))
        files = list(pathlib.Path(tmp).rglob("*.trace.json.gz"))
        if not files:
            raise RuntimeError("the profiler wrote no Perfetto trace (jax.profiler.trace)")
        events = json.load(gzip.open(files[0]))["traceEvents"]
    total, count = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("ph") == "X":
            total[e["name"]] += e["dur"]
            count[e["name"]] += 1
    # HLO thunks only: drop the runtime's own spans (C++ scopes such as PjRt executables, "$" markers)
    kernels = {k: v for k, v in total.items() if not (k.startswith(("ThunkExecutor", "$", "PjitFunction")) or "::" in k)}
    shapes = {}
    for m in re.finditer(r"^\s*%?(\S+) = (\S+) (\w+)\(", hlo, re.M):
        shapes[m.group(1)] = (m.group(2), m.group(3))
    by_class = collections.Counter()
    for k, us in kernels.items():
        shape, op = shapes.get(k, ("", ""))
        if op == "conditional" or k.startswith("cond"):
            cls = "conditionals (materialisation barriers)"
        elif op == "copy" or k.startswith("copy"):
            cls = "copies"
        elif k.startswith("while"):
            cls = "loop control"
        else:
            cls = _shape_class(shape, batch)
        by_class[cls] += us / n_steps
    per_step = sum(kernels.values()) / n_steps
    rows = [
        dict(kernel=k, us_per_step=us / n_steps, calls_per_step=count[k] / n_steps, shape=shapes.get(k, ("", ""))[0])
        for k, us in sorted(kernels.items(), key=lambda kv: -kv[1])[:top]
    ]
    return dict(
        batch=batch,
        n_steps=n_steps,
        fast_math=fast_math,
        barriers=barriers,
        api=api.name,
        wall_us_per_step=1e6 * wall / n_steps,
        candidate_steps_per_s=batch * n_steps / wall,
        kernels_per_step=sum(count[k] for k in kernels) / n_steps,
        kernel_us_per_step=per_step,
        by_output_shape={k: round(v, 1) for k, v in by_class.most_common()},
        top=rows,
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--plain", action="store_true", help="compile without snakejax.physics.algebra.FAST_MATH_OPTIONS")
    p.add_argument("--no-barriers", action="store_true", help="trace with snakejax.physics.algebra.BARRIERS off")
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.batch < 1 or args.steps < 1 or args.top < 0:
        p.error("--batch and --steps must be positive, --top non-negative")
    doc = profile(args.batch, args.steps, not args.plain, args.top, barriers=not args.no_barriers)
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"batch {doc['batch']}, fast math {doc['fast_math']}, barriers {doc['barriers']}: {doc['wall_us_per_step']:.0f} us/step wall, "
          f"{doc['candidate_steps_per_s']:,.0f} candidate-steps/s; {doc['kernels_per_step']:.0f} kernels/step, "
          f"{doc['kernel_us_per_step']:.0f} us/step of kernel time (all threads)")
    for k, v in doc["by_output_shape"].items():
        print(f"  {v:8.0f} us  {100 * v / doc['kernel_us_per_step']:5.1f}%  {k}")
    print("top kernels:")
    for r in doc["top"]:
        print(f"  {r['us_per_step']:8.1f} us  x{r['calls_per_step']:.0f}  {r['kernel'][:40]:40s} {r['shape'][:40]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
