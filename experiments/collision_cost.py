"""What self-collision costs: the fused kernel and MuJoCo, each with and without it, in one run.

Rows, each timed on the same machine in the same run (so the ratios are meaningful on a
shared one), per wall second and per CPU second:

* the fused CPU kernel (:mod:`snakejax.kernel`) on the objective's own rollout, on the
  permeable body and on the solid body (:data:`snakejax.model.spec.BODIES`: self-collision and
  one-sided stiff stops), 1 and 2 threads, float32, for two workloads:
  ``random`` — ``--batch`` random controllers of the original's 3-muscle tent layout;
  ``folding`` — ``--batch`` nudged copies of a gait that folds its body onto itself
  (``--gait``, default ``docs/data/permeable_gaits/wave_flat_seed1.json``, found on the
  permeable body, where it folds through itself);
* MuJoCo (``mujoco.rollout``, the project's MJCF export, Euler, ground contact) with and
  without its non-adjacent box–box collisions, 2 threads, under open-loop torques: for
  ``random`` a travelling wave per candidate (amplitudes 10–30), for ``folding`` the gait's own
  march torques (:meth:`~snakejax.control.controller.TentController.joint_torques`), the
  motion that folds it.

Prints and writes ``collision_cost.json`` to ``--out``: the records (``candidate_steps_per_s``,
``candidate_steps_per_cpu_s``, build seconds) and a summary with, per workload, the kernel's
solid/permeable throughput ratio and the kernel-to-MuJoCo ratios, with the CPU model and vector
width.

    python experiments/collision_cost.py [--batch 1024] [--steps 2000] [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import common  # noqa: E402


def kernel_row(spec, layout, thetas, n_steps, dt, threads, workload, body):
    import snakejax as sj

    row = common.kernel_throughput(spec.with_body(body), layout, thetas, sj.Plane(0.0), n_steps, dt, threads)
    return dict(workload=workload, body=body, **row)


def mujoco_row(spec, ctrl, dt, threads, workload, self_collision):
    import mujoco
    from mujoco import rollout as mj_rollout

    from snakejax.model.mjcf import worm_mjcf

    model = mujoco.MjModel.from_xml_string(worm_mjcf(spec, dt, ground=True, integrator="Euler",
                                                     self_collision=self_collision))
    data = [mujoco.MjData(model) for _ in range(threads)]
    mujoco.mj_forward(model, data[0])
    s0 = np.zeros(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(model, data[0], s0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    B, n_steps = ctrl.shape[0], ctrl.shape[1]
    init = np.repeat(s0[None], B, 0)
    with mj_rollout.Rollout(nthread=threads) as r:
        r.rollout(model, data, init, ctrl[:, :10])  # warm-up
        t0, c0 = time.perf_counter(), time.process_time()
        r.rollout(model, data, init, ctrl)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return dict(engine="mujoco", workload=workload, body="solid" if self_collision else "permeable", threads=threads,
                batch=B, n_steps=n_steps, seconds=wall, cpu_seconds=cpu, candidate_steps_per_s=B * n_steps / wall,
                candidate_steps_per_cpu_s=B * n_steps / cpu if cpu > 0 else None, version=mujoco.__version__)


def wave_controls(spec, n_steps, dt, batch):
    """A travelling wave per candidate, amplitude 10–30: (batch, n_steps, nj)."""
    t = np.arange(n_steps) * dt
    amp = np.linspace(10.0, 30.0, batch)
    mus = np.sin(2 * np.pi * (t[None, :, None] / 0.8 - np.arange(spec.n_muscles)[None, None] / spec.n_muscles))
    return amp[:, None, None] * mus @ spec.muscle_matrix().T


def gait_controls(saved, thetas, n_steps, dt):
    """The gait's march torques, open loop, for each copy: (batch, n_steps, nj)."""
    import jax
    import jax.numpy as jnp

    import snakejax as sj

    system = sj.make_system(saved.spec)
    ctrl = saved.layout.unflatten(jnp.asarray(thetas, jnp.float32))
    B = thetas.shape[0]
    t = jnp.asarray(np.arange(n_steps) * dt, jnp.float32)
    tau = jax.vmap(lambda tt: ctrl.joint_torques(system.muscle_map, jnp.full((B,), tt)))(t)  # (n_steps, nj, B)
    return np.transpose(np.asarray(tau, np.float64), (2, 0, 1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=2000, help="steps per timed call (default 2000: 1 s at 0.5 ms)")
    ap.add_argument("--gait", default="docs/data/permeable_gaits/wave_flat_seed1.json", help="the folding gait")
    ap.add_argument("--quick", action="store_true", help="the folding gait only, batch 64, 200 steps, 2 threads")
    ap.add_argument("--out", default="results/collision_cost")
    args = ap.parse_args(argv)
    if args.quick:
        args.batch, args.steps = 64, 200
    common.setup_jax()

    import snakejax as sj
    from snakejax.kernel import build

    dt = float(sj.DEFAULT_DT)
    saved = sj.resolve_controller(args.gait)
    workloads = common.cost_workloads(args.gait, "folding", args.batch, args.quick)
    threads_list = (2,) if args.quick else (1, 2)
    rows = []
    for workload, (spec, layout, thetas) in workloads.items():
        for body in ("permeable", "solid"):
            for threads in threads_list:
                rows.append(kernel_row(spec, layout, thetas, args.steps, dt, threads, workload, body))
                print(f"kernel {workload} {body} {threads} thr: {rows[-1]['candidate_steps_per_s']:.3g} steps/s",
                      flush=True)
        ctrl = (wave_controls(spec, args.steps, dt, args.batch) if workload == "random"
                else gait_controls(saved, thetas, args.steps, dt))
        for self_collision in (False, True):
            rows.append(mujoco_row(spec, ctrl, dt, 2, workload, self_collision))
            print(f"mujoco {workload} {rows[-1]['body']} 2 thr: {rows[-1]['candidate_steps_per_s']:.3g} steps/s",
                  flush=True)
    summary = {}
    for workload in workloads:
        def rate(engine, body, threads=2, per="candidate_steps_per_s", workload=workload):
            return next(r[per] for r in rows if (r["engine"], r["workload"], r["body"], r["threads"])
                        == (engine, workload, body, threads))
        s = {}
        for per in ("candidate_steps_per_s", "candidate_steps_per_cpu_s"):
            key = "wall" if per == "candidate_steps_per_s" else "cpu"
            s[f"kernel_solid_vs_permeable_{key}"] = rate("kernel", "solid", per=per) / rate("kernel", "permeable", per=per)
            s[f"mujoco_solid_vs_permeable_{key}"] = rate("mujoco", "solid", per=per) / rate("mujoco", "permeable", per=per)
            s[f"kernel_vs_mujoco_solid_{key}"] = rate("kernel", "solid", per=per) / rate("mujoco", "solid", per=per)
            s[f"kernel_vs_mujoco_permeable_{key}"] = (rate("kernel", "permeable", per=per)
                                                      / rate("mujoco", "permeable", per=per))
        summary[workload] = s
    doc = dict(command="python experiments/collision_cost.py " + " ".join(sys.argv[1:] if argv is None else argv),
               machine=dict(cpu_model=build.cpu_model(), vector_isa=build.vector_isa()), dt=dt, gait=args.gait,
               summary=summary, results=rows)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "collision_cost.json").write_text(json.dumps(doc, indent=2) + "\n")
    for workload, s in summary.items():
        print(f"{workload}: kernel solid/permeable {s['kernel_solid_vs_permeable_wall']:.2f} (wall) "
              f"{s['kernel_solid_vs_permeable_cpu']:.2f} (CPU); MuJoCo solid/permeable "
              f"{s['mujoco_solid_vs_permeable_wall']:.2f}; kernel/MuJoCo solid {s['kernel_vs_mujoco_solid_wall']:.1f}x")
    return doc


if __name__ == "__main__":
    main()
