"""A/B throughput of the fused kernel's scored rollout: this checkout against another.

    python experiments/kernel_ab.py --old /path/to/other/checkout [--rounds 5] [--batch 256]

Alternates ``--rounds`` runs of the two versions (each in a fresh process, the other
checkout first on ``PYTHONPATH``), so that drift of a shared machine hits both alike, and
prints one JSON object: per version the candidate-steps per wall second and per CPU second of
every run (the fastest of 3 calls after a warm-up, :func:`common.time_kernel`; one thread; the
default objective, worm and dt; float32), their medians, the ratio this/other, the CPU model
and vector width.  Both versions build
(or take from the cache) their own library first; building is not timed.

``--measure`` (internal) runs one measurement in this process and prints its JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

import common  # experiments/ (this script's folder) is on sys.path


def measure(batch: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import snakejax as sj
    from snakejax.engine import fused
    from snakejax.kernel import build

    spec, cfg = sj.WormSpec(), sj.ObjectiveConfig()
    lay = sj.ControllerLayout(n_muscles=spec.n_muscles)
    avals, leaves = fused.ground_avals_of(sj.Plane(0.0), sj.ContactParams(), jnp.dtype("float32"))
    kern = fused.kernel_evaluator(spec, lay, cfg, "float32", avals)
    th = np.asarray(lay.sample(jax.random.PRNGKey(0), (batch,)), np.float32)
    lanes = fused.kernel_lanes(th, np.float32)
    shared = [np.asarray(x) for x in leaves] + [np.float32(sj.DEFAULT_DT)]
    n = sj.horizon_steps(cfg, sj.DEFAULT_DT)
    out, wall, cpu = common.time_kernel(kern, lanes, shared, n, threads=1)
    steps = batch * n
    return {"steps_per_s": steps / wall, "steps_per_cpu_s": steps / cpu,
            "score_sum": float(np.asarray(out.score, np.float64).sum()), "cpu": build.cpu_model(),
            "vector": build.vector_isa(), "source_bytes": len(kern.source)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--old", help="the other checkout (its folder holding snakejax/)")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.batch < 1 or args.rounds < 1:
        p.error("--batch and --rounds must be positive")
    if args.measure:
        print(json.dumps(measure(args.batch)))
        return
    if not args.old or not os.path.isdir(os.path.join(args.old, "snakejax")):
        p.error(f"--old must name a checkout holding snakejax/, got {args.old!r}")
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    runs = {"this": [], "other": []}
    for _ in range(args.rounds):
        for name, root in (("other", os.path.abspath(args.old)), ("this", here)):
            env = {**os.environ, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
            cmd = [sys.executable, os.path.abspath(__file__), "--measure", "--batch", str(args.batch)]
            res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True, cwd=root)
            runs[name].append(json.loads(res.stdout.strip().splitlines()[-1]))
    summary = {}
    for name, rs in runs.items():
        summary[name] = {"steps_per_s": [r["steps_per_s"] for r in rs],
                         "steps_per_cpu_s": [r["steps_per_cpu_s"] for r in rs],
                         "median_steps_per_s": statistics.median(r["steps_per_s"] for r in rs),
                         "median_steps_per_cpu_s": statistics.median(r["steps_per_cpu_s"] for r in rs),
                         "score_sum": rs[0]["score_sum"], "source_bytes": rs[0]["source_bytes"]}
    ratio = {k: summary["this"][f"median_{k}"] / summary["other"][f"median_{k}"] for k in ("steps_per_s", "steps_per_cpu_s")}
    print(json.dumps({"batch": args.batch, "rounds": args.rounds, "cpu": runs["this"][0]["cpu"],
                      "vector": runs["this"][0]["vector"], "ratio_this_over_other": ratio,
                      "same_scores": summary["this"]["score_sum"] == summary["other"]["score_sum"], **summary}, indent=1))


if __name__ == "__main__":
    main()
