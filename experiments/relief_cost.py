"""What relief contact costs: the fused kernel on a bump field with and without its peak probes.

Rows, each timed on the same machine in the same run (so the ratios are meaningful on a shared
one), per wall second and per CPU second: the fused CPU kernel (:mod:`snakejax.kernel`) on the
objective's own rollout over a bump field (``Bumps`` with the default height, width and density;
every lane its own field), float32, 1 and 2 threads, with corner contact only
(``relief_contact=False``) and with relief contact (every bump within a segment's reach a contact
probe, :mod:`snakejax.physics.relief`), for two workloads:

* ``random`` — ``--batch`` random controllers of the original's 3-muscle tent layout on the
  default (solid) worm;
* ``gait`` — ``--batch`` nudged copies of a shipped gait (``--gait``, default
  ``docs/controllers/solid_default_seed0.json``) on the body it records.

Each kernel's size and build time are recorded with it (the probes are one loop over slots, so
the kernel with relief is about the size of the kernel without).

Prints and writes ``relief_cost.json`` to ``--out``: the records (``candidate_steps_per_s``,
``candidate_steps_per_cpu_s``, build seconds, library and source bytes) and, per workload, the kernel's
relief/corners throughput ratio (wall and CPU), with the CPU model and vector width.

    python experiments/relief_cost.py [--batch 1024] [--steps 2000] [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import common  # noqa: E402


def kernel_row(spec, layout, thetas, terrain, n_steps, dt, threads, workload, relief):
    row = common.kernel_throughput(dataclasses.replace(spec, relief_contact=relief), layout, thetas, terrain, n_steps,
                                   dt, threads)
    return dict(workload=workload, contact="relief" if relief else "corners", **row)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=2000, help="steps per timed call (default 2000: 1 s at 0.5 ms)")
    ap.add_argument("--gait", default="docs/controllers/solid_default_seed0.json", help="the shipped gait")
    ap.add_argument("--quick", action="store_true", help="the gait only, batch 64, 200 steps, 2 threads")
    ap.add_argument("--out", default="results/relief_cost")
    args = ap.parse_args(argv)
    if args.batch < 1 or args.steps < 1:
        ap.error("--batch and --steps must be at least 1")
    if args.quick:
        args.batch, args.steps = 64, 200
    common.setup_jax()

    import snakejax as sj
    from snakejax.kernel import build

    dt = float(sj.DEFAULT_DT)
    terrain = sj.Bumps(seed=np.arange(args.batch, dtype=np.int32))
    workloads = common.cost_workloads(args.gait, "gait", args.batch, args.quick)
    threads_list = (2,) if args.quick else (1, 2)
    rows = []
    for workload, (spec, layout, thetas) in workloads.items():
        for relief in (False, True):
            for threads in threads_list:
                rows.append(kernel_row(spec, layout, thetas, terrain, args.steps, dt, threads, workload, relief))
                print(f"kernel {workload} {rows[-1]['contact']} {threads} thr: "
                      f"{rows[-1]['candidate_steps_per_s']:.3g} steps/s", flush=True)
    summary = {}
    for workload in workloads:
        s = {}
        for threads in threads_list:
            def rate(contact, per, threads=threads, workload=workload):
                return next(r[per] for r in rows if (r["workload"], r["contact"], r["threads"])
                            == (workload, contact, threads))
            s[f"relief_vs_corners_wall_{threads}thr"] = (rate("relief", "candidate_steps_per_s")
                                                        / rate("corners", "candidate_steps_per_s"))
            s[f"relief_vs_corners_cpu_{threads}thr"] = (rate("relief", "candidate_steps_per_cpu_s")
                                                       / rate("corners", "candidate_steps_per_cpu_s"))
        summary[workload] = s
    doc = dict(command="python experiments/relief_cost.py " + " ".join(sys.argv[1:] if argv is None else argv),
               machine=dict(cpu_model=build.cpu_model(), vector_isa=build.vector_isa()), dt=dt, gait=args.gait,
               terrain=dict(kind="bumps", height=float(terrain.bump_height), width=float(terrain.bump_width),
                            density=float(terrain.density), seeds="one per lane, 0..batch-1"),
               summary=summary, results=rows)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "relief_cost.json").write_text(json.dumps(doc, indent=2) + "\n")
    for workload, s in summary.items():
        print(workload + ": relief/corners " + ", ".join(f"{k} {v:.2f}" for k, v in s.items()))
    return doc


if __name__ == "__main__":
    main()
