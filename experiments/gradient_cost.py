"""What does a gradient cost?  Reverse mode (plain and checkpointed) against forward mode.

    python experiments/gradient_cost.py [--out results/gradient_cost] [--quick] [--dtype float32]

For each (horizon, batch) setting it compiles four programs over a batch of random
controllers — the rollout value alone, reverse-mode value-and-gradient storing every step,
reverse mode with ``checkpoint_every = √n``, and forward mode over the 28 directions —
and records the median wall time per call after compilation, the ratio to the value-only
program (the unit a budget in simulated steps is counted in) and XLA's temporary-buffer
size from ``jit(...).lower(...).compile().memory_analysis()``.

Writes ``cost.json`` (every record, the machine, and the chosen default) and ``cost.md``
(a table).  The default gradient mode in :mod:`snakejax.engine.gradients` is the cheaper one
here; the budgets of ``experiments/gradient_vs_annealing.py`` charge a gradient at the
ratio that script re-measures on its own machine.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import time


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/gradient_cost")
    p.add_argument("--quick", action="store_true", help="one short horizon, batch 2, one repeat")
    p.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    import jax

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import snakejax as sj
    from snakejax import gradients
    from snakejax.control.gait import GaitConfig
    from snakejax.task.objective import ObjectiveConfig, horizon_steps

    dt = sj.DEFAULT_DT
    smooth = dict(pause="pd", switching="smooth")
    settings = [
        # (label, objective, batch)
        (
            "1 cycle, 0.5 s march + 0.3 s pause",
            ObjectiveConfig(GaitConfig(march_time=0.5, max_pause=0.3, **smooth), 1),
            8,
        ),
        ("3 cycles, 3 s march + 2 s pause (the original's 15 s)", ObjectiveConfig(GaitConfig(**smooth), 3), 1),
    ]
    if args.quick:
        settings = [
            (
                "1 cycle, 0.2 s march + 0.2 s pause",
                ObjectiveConfig(GaitConfig(march_time=0.2, max_pause=0.2, **smooth), 1),
                2,
            )
        ]
    repeats = 1 if args.quick else args.repeats
    f = jnp.dtype(args.dtype)
    system = sj.make_system(dtype=f)
    layout = sj.ControllerLayout()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    t_all = time.perf_counter()
    for label, cfg, batch in settings:
        n = horizon_steps(cfg, dt)
        thetas = layout.sample(jax.random.PRNGKey(0), (batch,), dtype=f)
        recs = gradients.measure_cost(system, thetas, dt, n, layout, cfg, repeats=repeats)
        for r in recs:
            d = r.as_dict()
            d.update(horizon=label, horizon_s=cfg.max_time)
            rows.append(d)
            print(json.dumps(d), flush=True)
    rev = [r for r in rows if r["name"] == "reverse-checkpoint"]
    fwd = [r for r in rows if r["name"] == "forward"]
    rev_ratio = float(np.median([r["ratio"] for r in rev]))
    fwd_ratio = float(np.median([r["ratio"] for r in fwd]))
    default = "reverse" if rev_ratio <= fwd_ratio else "forward"
    summary = dict(
        machine=dict(
            platform=platform.platform(),
            processor=platform.processor(),
            cpus=os.cpu_count(),
            backend=jax.default_backend(),
            jax=jax.__version__,
        ),
        dtype=args.dtype,
        dt=dt,
        records=rows,
        reverse_checkpoint_ratio=rev_ratio,
        forward_ratio=fwd_ratio,
        chosen_default=default,
        seconds=time.perf_counter() - t_all,
    )
    (out / "cost.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = [
        f"# Gradient cost ({args.dtype}, dt = {dt} s, {jax.default_backend()}, {os.cpu_count()} CPUs)",
        "",
        "| horizon | steps | batch | program | checkpoint | s/call | × value | temp MiB | compile s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['horizon']} | {r['n_steps']} | {r['batch']} | {r['name']} | {r['checkpoint_every'] or '-'} | "
            f"{r['seconds']:.4g} | {r['ratio']:.2f} | {r['temp_bytes'] / 2**20:.1f} | {r['compile_seconds']:.1f} |"
        )
    lines += [
        "",
        f"Median ratio: reverse (checkpointed) {rev_ratio:.2f}, forward {fwd_ratio:.2f} → default **{default}**.",
        "",
    ]
    (out / "cost.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
