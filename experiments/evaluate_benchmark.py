"""Time :func:`snakejax.engine.evaluate.evaluate` on a batch of random controllers.

    python experiments/evaluate_benchmark.py [--batch 256] [--chunk 16] [--dt 2e-3] [--x64]

Prints one JSON object: the compile time of the chunk function (ahead-of-time
``lower().compile()``, the very program :func:`~snakejax.engine.evaluate.evaluate` runs: the
chunk of :func:`~snakejax.engine.xla.default_chunk`, fast math where the chunk is
lane-safe), the wall time of a first and a second :func:`evaluate` call (each on
a fresh random batch; the second reuses the compiled function), the per-worm-step cost and a
summary of the scores.
"""

from __future__ import annotations

import argparse
import json
import time


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--chunk", type=int, default=None, help="default: snakejax.engine.xla.default_chunk(batch)")
    p.add_argument("--dt", type=float, default=None, help="default: snakejax.engine.evaluate.DEFAULT_DT")
    p.add_argument("--slope", type=float, default=0.0)
    p.add_argument("--x64", action="store_true")
    args = p.parse_args()

    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    from snakejax.control.controller import ControllerLayout
    from snakejax.engine.evaluate import DEFAULT_DT, evaluate
    from snakejax.engine.xla import compiled_evaluator, default_chunk
    from snakejax.model.spec import WormSpec
    from snakejax.model.system import ContactParams
    from snakejax.model.terrain import Plane as sj_Plane
    from snakejax.physics import algebra
    from snakejax.task.objective import ObjectiveConfig, horizon_steps

    dt = DEFAULT_DT if args.dt is None else args.dt
    n_dev = len(jax.devices())
    chunk = default_chunk(args.batch, n_dev) if args.chunk is None else args.chunk
    fast_math = algebra.fast_math_safe(chunk, n_dev)  # as evaluate decides
    layout = ControllerLayout()
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    batches = [np.asarray(layout.sample(k, (args.batch,))) for k in (k1, k2)]
    n_steps = horizon_steps(ObjectiveConfig(), dt)
    f = jnp.result_type(float)
    fn = compiled_evaluator(WormSpec(), layout, ObjectiveConfig(), n_steps, jnp.dtype(f).name, fast_math)
    t0 = time.perf_counter()
    fn.lower(jnp.asarray(batches[0][:chunk], f), jnp.zeros(chunk, jnp.uint32), sj_Plane(args.slope), ContactParams(),
             jnp.asarray(dt, f)).compile()
    compile_s = time.perf_counter() - t0
    times, outs = [], []
    for th in batches:
        t0 = time.perf_counter()
        out = jax.block_until_ready(evaluate(th, dt=dt, slope=args.slope, chunk_size=chunk))
        times.append(time.perf_counter() - t0)
        outs.append(out)
    out = outs[1]
    valid = np.asarray(out.valid)
    score = np.asarray(out.score)
    print(
        json.dumps(
            {
                "batch": args.batch,
                "chunk_size": chunk,
                "fast_math": fast_math,
                "dt": dt,
                "n_steps": n_steps,
                "dtype": str(out.score.dtype),
                "devices": [str(d) for d in jax.devices()],
                "compile_s": round(compile_s, 2),
                "first_call_s": round(times[0], 2),
                "second_call_s": round(times[1], 2),
                "us_per_worm_step": round(1e6 * times[1] / (args.batch * n_steps), 2),
                "blew_up": int(np.sum(np.asarray(out.blew_up))),
                "fell": int(np.sum(np.asarray(out.fell))),
                "valid": int(np.sum(valid)),
                "score_max": float(score.max()),
                "score_median": float(np.median(score)),
                "best_body_lengths_per_s": float(np.nanmax(np.asarray(out.body_lengths_per_s))),
            }
        )
    )


if __name__ == "__main__":
    main()
