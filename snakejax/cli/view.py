"""``snakejax view CONTROLLER|RUN_DIR [-o view.html]``: the interactive 3D page of a gait.

Writes one self-contained HTML file (three.js inlined; it opens from disk, offline) showing the
controller on its own task: the terrain, slope, heading and gait timing its file records (a run
folder's ``config.json``), unless the ground options below say otherwise.  The score on the page
is ``snakejax evaluate``'s under the same settings (the page names the command).

    snakejax view runs/seed0                       # runs/seed0/view.html
    snakejax view lee2009 --copies 8 -o lee.html   # with 7 nudged ghosts
    snakejax view a.json --compare b.json --seconds 6
"""

from __future__ import annotations

import math
import pathlib

from .defaults import PRESETS, TERRAIN_KINDS
from .options import check_out_file, controller_from_args, plain

GROUND = ("terrain", "slope", "bump_height", "bump_width", "bump_density", "terrain_seed")


def add_arguments(p):
    what = f"a preset ({', '.join(PRESETS)}), a controller JSON file or a snakejax train run folder"
    p.add_argument("controller", nargs="?", default=None, metavar="CONTROLLER|RUN_DIR",
                   help=f"the controller: {what} (or --controller)")
    p.add_argument("--controller", dest="controller_option", metavar="CONTROLLER", default=None,
                   help=f"the controller, as an option: {what} (default: the positional argument)")
    p.add_argument("-o", "--out", default=None,
                   help="HTML path (default: RUN_DIR/view.html, NAME.html beside a JSON file, ./NAME.html for a preset)")
    p.add_argument("--copies", type=int, default=1,
                   help="draw K worms: the controller and K-1 copies nudged by 1e-4 of each bound range, as ghosts")
    p.add_argument("--compare", default=None, metavar="OTHER",
                   help="a second controller (preset, JSON file or run folder) beside it on the same ground (default: none)")
    p.add_argument("--seconds", type=float, default=None,
                   help="simulated seconds shown (default: the task's whole scored horizon)")
    g = p.add_argument_group("ground and heading (each defaults to the controller's task)")
    g.add_argument("--terrain", choices=TERRAIN_KINDS, default=None, help="ground: flat, slope or bumps (default: the task's)")
    g.add_argument("--slope", type=float, default=None, help="slope ratio, rise per unit +x (default: the task's)")
    g.add_argument("--bump-height", type=float, default=None, help="largest bump height, length units (default: the task's)")
    g.add_argument("--bump-width", type=float, default=None, help="bump radius, length units (default: the task's)")
    g.add_argument("--bump-density", type=float, default=None,
                   help="fraction of lattice cells holding a bump (default: the task's)")
    g.add_argument("--terrain-seed", type=int, default=None, help="the bump field's seed (default: the task's first)")
    g.add_argument("--heading", type=float, default=None,
                   help="target direction of travel, degrees from +x (default: the task's)")


def _default_out(name: str, src) -> pathlib.Path:
    if src.run is not None or (src.path is not None and src.path.is_dir()):
        return src.path / "view.html"
    if src.path is not None:
        return src.path.with_suffix(".html")
    return pathlib.Path(f"{src.saved.name or name}.html")


def run(args) -> int:
    name = controller_from_args(args)
    if args.out is not None:
        check_out_file(args.out)
    if args.copies < 1:
        raise ValueError(f"--copies must be a positive integer, got {args.copies}")
    if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds > 0):
        raise ValueError(f"--seconds must be positive and finite, got {plain(args.seconds)}")
    for flag in ("slope", "bump_height", "bump_width", "bump_density", "heading"):
        v = getattr(args, flag)
        if v is not None and not math.isfinite(v):
            raise ValueError(f"--{flag.replace('_', '-')} must be finite, got {plain(v)}")
    from ..viz.scene import load_source, task_terrain
    from ..viz.view import MAX_SECONDS, page_html, save_page, view_data

    if args.seconds is not None and args.seconds > MAX_SECONDS:
        raise ValueError(f"--seconds must be at most {MAX_SECONDS:g}, got {plain(args.seconds)}")
    src = load_source(name)
    other = None if args.compare is None else load_source(args.compare)
    out = pathlib.Path(args.out) if args.out else check_out_file(_default_out(name, src), "--out (default)")
    if (src.run or {}).get("dtype", (src.saved.physics or {}).get("dtype")) == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)
    typed = {k: getattr(args, k) for k in GROUND if getattr(args, k) is not None}
    terrain = None
    if typed:
        try:
            terrain = task_terrain(src.saved.task, **typed)
        except ValueError as e:
            raise ValueError(f"--terrain: {e}") from None
    data = view_data(src, compare=other, copies=args.copies, seconds=args.seconds, terrain=terrain,
                     heading_deg=args.heading)
    save_page(page_html(data), out)
    for w in data["worms"]:
        if w["role"] != "copy":
            o = w["outcome"]
            score = "blew up" if o["blew_up"] else ("no score: the cycles end after the seconds shown"
                                                     if not o["completed"] else f"score {o['score']:.6g} length/s")
            print(f"{w['name']}: {score}")
    print(f"scene: {data['scene']} (the same score: {data['evaluate']})")
    print(f"wrote {out}")
    return 0
