"""``snakejax animate [--controller] CONTROLLER``: render the GIF (and side view) of any controller."""

from __future__ import annotations

import pathlib

from .defaults import DEFAULT_DT, FRICTION
from .options import (
    add_controller_argument,
    add_terrain_arguments,
    check_out_file,
    controller_from_args,
    heading_from_args,
    plain,
    terrain_from_args,
    terrain_label,
)


def add_arguments(p):
    add_controller_argument(p)
    p.add_argument("--out", default=None, help="GIF path (default: next to the controller, or ./<name>.gif)")
    add_terrain_arguments(p, several=False)
    p.add_argument("--friction", type=float, default=FRICTION, help="Coulomb friction coefficient")
    p.add_argument("--dt", type=float, default=DEFAULT_DT, help="simulation step in s")
    p.add_argument("--dtype", choices=["float32", "float64"], default="float32", help="precision")


def run(args) -> int:
    name = controller_from_args(args)
    if args.out is not None:
        check_out_file(args.out)
    if not args.dt > 0:
        raise ValueError(f"--dt must be positive, got {plain(args.dt)}")
    from ..control.files import resolve_controller

    saved = resolve_controller(name)
    src = pathlib.Path(name)
    default = src.with_suffix(".gif") if src.suffix == ".json" else pathlib.Path(f"{saved.name or 'controller'}.gif")
    out = pathlib.Path(args.out) if args.out else check_out_file(default, "--out (default)")
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.dtype == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)
    from ..task.objective import ObjectiveConfig
    from ..viz.figures import scored_gait
    from ..viz.render import _mpl, gait_figure, save_gif

    terrain = terrain_from_args(args)
    system, outcome, states, frame_dt, phases = scored_gait(
        saved.params, saved.layout, saved.spec, ObjectiveConfig(heading=heading_from_args(args)), terrain,
        args.friction, args.dt, args.dtype
    )
    save_gif(system, states, out, fps=int(round(1 / frame_dt)), max_frames=240)
    title = f"{saved.name} gait: score {float(outcome.score):.3f} units/s ({terrain_label(args)})"
    fig = gait_figure(system, states, out.with_suffix(".png"), n_snapshots=8, title=title, phases=phases,
                     outcome=outcome)
    _mpl().close(fig)
    print(f"wrote {out}")
    print(f"wrote {out.with_suffix('.png')}")
    return 0
