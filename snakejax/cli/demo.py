"""``snakejax demo``: a travelling-wave gait, simulated and drawn.

Each muscle k gets ``A sin(2π t / T − k·φ)``; the muscle map spreads it to its joints.  This
is a fixed, hand-written program (not learned), to show the simulator working end to end.
"""

from __future__ import annotations

import json
import math

from .defaults import DEFAULT_DT
from .options import check_out_folder, plain


def travelling_wave(system, amplitude: float = 25.0, period: float = 0.7, phase: float = 1.2):
    """Open-loop joint torques ``t (*batch) ↦ (nj, *batch)`` of a backward-travelling muscle wave."""
    import jax.numpy as jnp

    nm = system.muscle_map.shape[1]
    lag = jnp.arange(nm, dtype=system.dtype) * phase

    def program(t):
        t = jnp.asarray(t)
        muscle = amplitude * jnp.sin(2 * jnp.pi * t[None] / period - lag.reshape((nm,) + (1,) * t.ndim))
        return jnp.tensordot(system.muscle_map, muscle, axes=1)

    return program


def add_arguments(p):
    p.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    p.add_argument("--seconds", type=float, default=4.0, help="simulated time (s)")
    p.add_argument("--dt", type=float, default=DEFAULT_DT, help="time step (s)")
    p.add_argument("--slope", type=float, default=0.0, help="terrain slope ratio (rise over run along +x)")
    p.add_argument("--amplitude", type=float, default=25.0, help="muscle torque amplitude")
    p.add_argument("--period", type=float, default=0.7, help="wave period (s)")


def run(args) -> int:
    out = check_out_folder(args.out)
    for flag in ("dt", "seconds", "period"):
        v = getattr(args, flag)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"--{flag} must be positive, got {plain(v)}")
    for flag in ("slope", "amplitude"):
        if not math.isfinite(getattr(args, flag)):
            raise ValueError(f"--{flag} must be finite, got {plain(getattr(args, flag))}")
    import jax

    from ..model.state import frames
    from ..model.system import make_system
    from ..model.terrain import Plane
    from ..physics.kinematics import initial_state
    from ..physics.quantities import center_of_mass
    from ..physics.simulate import simulate
    from ..viz.render import gait_figure, save_gif

    out.mkdir(parents=True, exist_ok=True)
    system = make_system(terrain=Plane(args.slope))
    s0 = initial_state(system)
    stride = max(1, int(round(0.04 / args.dt)))
    n = max(stride, int(round(args.seconds / args.dt)) // stride * stride)
    program = travelling_wave(system, args.amplitude, args.period)
    traj = jax.jit(lambda s: simulate(system, s, program, args.dt, n, stride=stride))(s0)
    traj.raise_if_blew_up()
    states = frames(traj.states, first=s0)
    fig = gait_figure(system, states, out / "side_view.png", title="snakejax demo: travelling-wave torques")
    import matplotlib.pyplot as plt

    plt.close(fig)
    gif = save_gif(system, states, out / "demo.gif", fps=int(round(1 / (stride * args.dt))))
    advance = float(center_of_mass(system, traj.final)[0] - center_of_mass(system, s0)[0])
    summary = dict(
        seconds=n * args.dt,
        dt=args.dt,
        advance=advance,
        speed=advance / (n * args.dt),
        max_penetration=float(traj.max_depth),
        side_view=str(out / "side_view.png"),
        gif=str(gif),
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"wrote {out / 'side_view.png'}")
    print(f"wrote {gif}")
    print(f"advance {advance:.3f} units in {n * args.dt:.2f} s ({summary['speed']:.3f} units/s)")
    return 0
