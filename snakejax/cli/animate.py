"""``snakejax animate CONTROLLER.json``: render the GIF (and side view) of any controller."""

from __future__ import annotations

import pathlib

from ..control.files import resolve_controller
from ..task.evaluate import DEFAULT_DT
from ..task.objective import ObjectiveConfig
from ..viz.figures import gait_trajectory
from ..viz.render import _mpl, gait_figure, save_gif
from .options import add_terrain_arguments, heading_from_args, terrain_from_args, terrain_label


def add_arguments(p):
    p.add_argument("controller", help="lee2009 or a controller JSON file")
    p.add_argument("--out", default=None, help="GIF path (default: next to the controller, or ./<name>.gif)")
    add_terrain_arguments(p, several=False)
    p.add_argument("--friction", type=float, default=1.0)
    p.add_argument("--dt", type=float, default=DEFAULT_DT)
    p.add_argument("--dtype", choices=["float32", "float64"], default="float32")


def run(args) -> int:
    saved = resolve_controller(args.controller)
    if not args.dt > 0:
        raise ValueError(f"--dt must be positive, got {args.dt}")
    src = pathlib.Path(args.controller)
    default = src.with_suffix(".gif") if src.suffix == ".json" else pathlib.Path(f"{saved.name or 'controller'}.gif")
    out = pathlib.Path(args.out) if args.out else default
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.dtype == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)
    terrain = terrain_from_args(args)
    system, outcome, states, frame_dt = gait_trajectory(
        saved.params, saved.layout, saved.spec, ObjectiveConfig(heading=heading_from_args(args)), terrain,
        args.friction, args.dt, args.dtype
    )
    save_gif(system, states, out, fps=int(round(1 / frame_dt)), max_frames=240)
    title = f"{saved.name} gait: score {float(outcome.score):.3f} units/s ({terrain_label(args)})"
    fig = gait_figure(system, states, out.with_suffix(".png"), n_snapshots=8, title=title)
    _mpl().close(fig)
    print(f"wrote {out}")
    print(f"wrote {out.with_suffix('.png')}")
    return 0
