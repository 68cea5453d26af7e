"""Command-line options shared by ``snakejax train``, ``evaluate`` and ``animate``: the ground.

    --terrain flat|slope|bumps  [--slope S] [--bump-height H] [--bump-width W]
        [--bump-density D] [--terrain-seed SEED] [--terrains K]  [--heading DEG]

``flat`` and ``slope`` are a plane (``--slope``; ``--slope`` alone implies ``slope``),
``bumps`` is :class:`snakejax.model.terrain.Bumps` over that slope.  ``--terrains K`` scores
each controller on K seeded bump fields (seeds SEED … SEED+K−1); ``--heading`` is the target
direction of travel in degrees from +x (counter-clockwise seen from above).
"""

from __future__ import annotations

import math

from ..model.terrain import BUMP_DENSITY, BUMP_HEIGHT, BUMP_WIDTH, TERRAIN_KINDS, make_terrain


def add_terrain_arguments(p, *, slope: float = 0.0, several: bool = True, heading: bool = True) -> None:
    """Add the ground options to parser ``p`` (``several``: also ``--terrains``)."""
    g = p.add_argument_group("terrain")
    g.add_argument("--terrain", choices=TERRAIN_KINDS, default=None,
                   help="ground: flat, slope (--slope) or bumps over the slope (default flat, or slope if --slope)")
    g.add_argument("--slope", type=float, default=slope, help=f"slope ratio, rise per unit +x (default {slope:g})")
    g.add_argument("--bump-height", type=float, default=BUMP_HEIGHT,
                   help=f"largest bump height, length units (default {BUMP_HEIGHT:g})")
    g.add_argument("--bump-width", type=float, default=BUMP_WIDTH,
                   help=f"bump radius, length units (default {BUMP_WIDTH:g})")
    g.add_argument("--bump-density", type=float, default=BUMP_DENSITY,
                   help=f"fraction of lattice cells holding a bump (default {BUMP_DENSITY:g})")
    g.add_argument("--terrain-seed", type=int, default=0, help="first bump field's seed (default 0)")
    if several:
        g.add_argument("--terrains", type=int, default=1,
                       help="score on K seeded bump fields (seeds SEED..SEED+K-1) and average (default 1)")
    if heading:
        g.add_argument("--heading", type=float, default=0.0,
                       help="target direction of travel, degrees from +x (default 0, the original's objective)")


def terrain_kind(args) -> str:
    """``--terrain``, defaulting to ``slope`` when ``--slope`` is non-zero."""
    if args.terrain is not None:
        return args.terrain
    return "slope" if args.slope != 0.0 else "flat"


def terrain_from_args(args):
    """The :class:`~snakejax.model.terrain.Terrain` the options describe (``ValueError`` naming
    the option on bad input)."""
    for flag in ("slope", "bump_height", "bump_width", "bump_density"):
        v = getattr(args, flag)
        if not math.isfinite(v):
            raise ValueError(f"--{flag.replace('_', '-')} must be finite, got {v!r}")
    if getattr(args, "terrains", 1) < 1:
        raise ValueError(f"--terrains must be a positive integer, got {args.terrains!r}")
    kind = terrain_kind(args)
    if getattr(args, "terrains", 1) > 1 and kind != "bumps":
        raise ValueError(f"--terrains {args.terrains} needs --terrain bumps (a plane has one field)")
    try:
        return make_terrain(kind, args.slope, args.bump_height, args.bump_width, args.bump_density, args.terrain_seed)
    except ValueError as e:
        raise ValueError(f"--terrain {kind}: {e}") from None


def heading_from_args(args) -> float:
    """``--heading`` in radians."""
    if not math.isfinite(args.heading):
        raise ValueError(f"--heading must be finite (degrees), got {args.heading!r}")
    return math.radians(args.heading)


def terrain_label(args) -> str:
    """A short description for titles and text output."""
    kind = terrain_kind(args)
    if kind == "bumps":
        k = getattr(args, "terrains", 1)
        seeds = f"seed {args.terrain_seed}" if k == 1 else f"seeds {args.terrain_seed}..{args.terrain_seed + k - 1}"
        return f"bumps H {args.bump_height:g} W {args.bump_width:g} ({seeds}), slope {args.slope:g}"
    return f"slope {args.slope:g}"
