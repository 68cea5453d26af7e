"""Command-line pieces shared by the commands: the ground options, the controller argument,
``--out`` checks, the help formatter and plain numbers in messages.

    --terrain flat|slope|bumps  [--slope S] [--bump-height H] [--bump-width W]
        [--bump-density D] [--terrain-seed SEED] [--terrains K]  [--heading DEG]

``flat`` and ``slope`` are a plane (``--slope``; ``--slope`` alone implies ``slope``),
``bumps`` is :class:`snakejax.model.terrain.Bumps` over that slope.  ``--terrains K`` scores
each controller on K seeded bump fields (seeds SEED … SEED+K−1); ``--heading`` is the target
direction of travel in degrees from +x (counter-clockwise seen from above).

Nothing here imports jax (``--help`` stays fast); the defaults shown come from
:mod:`snakejax.cli.defaults`.
"""

from __future__ import annotations

import argparse
import math
import os
import pathlib

from .defaults import BUMP_DENSITY, BUMP_HEIGHT, BUMP_WIDTH, PRESETS, TERRAIN_KINDS

TERRAIN_DEFAULTS = {"slope": 0.0, "bump_height": BUMP_HEIGHT, "bump_width": BUMP_WIDTH,
                    "bump_density": BUMP_DENSITY, "terrain_seed": 0, "terrains": 1, "heading": 0.0}


class HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default: ``(default: X)`` unless the text already
    names it, ``(default: off)`` for a switch."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or not action.option_strings or action.default is argparse.SUPPRESS:
            return text
        if action.nargs == 0:
            return f"{text} (default: off)"
        return f"{text} (default: %(default)s)"


def plain(v) -> str:
    """A number (or anything) as a person types it: ``1.5``, not ``np.float64(1.5)``."""
    if hasattr(v, "item") and getattr(v, "shape", None) == ():
        v = v.item()
    if isinstance(v, float):
        return repr(v)
    return str(v)


def on_off(text: str) -> bool:
    """``on`` / ``off`` (an argparse ``type``) as True / False."""
    if text not in ("on", "off"):
        raise argparse.ArgumentTypeError(f"expected on or off, got {text!r}")
    return text == "on"


def comma_list(text: str, flag: str, kind=float) -> list:
    """``"a,b,c"`` as a list of ``kind`` (``float`` or ``int``); ``ValueError`` naming ``flag`` for
    anything else or an empty list."""
    what = "numbers" if kind is float else "integers"
    try:
        values = [kind(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{flag} must be comma-separated {what}, got {text!r}") from None
    if not values:
        raise ValueError(f"{flag} must list at least one value, got {text!r}")
    return values


def add_terrain_arguments(p, *, slope: float = 0.0, several: bool = True, heading: bool = True,
                          unset: bool = False) -> None:
    """Add the ground options to parser ``p`` (``several``: also ``--terrains``).

    ``unset``: every option defaults to None (so a command can tell which were typed; it fills
    them with :func:`fill_terrain_defaults`), the help still showing the real default.
    """
    d = {**TERRAIN_DEFAULTS, "slope": slope}

    def default(name):
        return None if unset else d[name]

    g = p.add_argument_group("terrain")
    g.add_argument("--terrain", choices=TERRAIN_KINDS, default=None,
                   help="ground: flat, slope (--slope) or bumps over the slope (default flat, or slope if --slope)")
    g.add_argument("--slope", type=float, default=default("slope"),
                   help=f"slope ratio, rise per unit +x (default {slope:g})")
    g.add_argument("--bump-height", type=float, default=default("bump_height"),
                   help=f"largest bump height, length units (default {BUMP_HEIGHT:g})")
    g.add_argument("--bump-width", type=float, default=default("bump_width"),
                   help=f"bump radius, length units (default {BUMP_WIDTH:g})")
    g.add_argument("--bump-density", type=float, default=default("bump_density"),
                   help=f"fraction of lattice cells holding a bump (default {BUMP_DENSITY:g})")
    g.add_argument("--terrain-seed", type=int, default=default("terrain_seed"), help="first bump field's seed (default 0)")
    if several:
        g.add_argument("--terrains", type=int, default=default("terrains"),
                       help="score on K seeded bump fields (seeds SEED..SEED+K-1) and average (default 1)")
    if heading:
        g.add_argument("--heading", type=float, default=default("heading"),
                       help="target direction of travel, degrees from +x (default 0, the original's objective)")


def fill_terrain_defaults(args, slope: float = 0.0) -> None:
    """Set the ground options left unset (None) by ``add_terrain_arguments(unset=True)``."""
    for name, value in {**TERRAIN_DEFAULTS, "slope": slope}.items():
        if getattr(args, name, value) is None:
            setattr(args, name, value)


def terrain_kind(args) -> str:
    """``--terrain``, defaulting to ``slope`` when ``--slope`` is non-zero."""
    if args.terrain is not None:
        return args.terrain
    return "slope" if args.slope != 0.0 else "flat"


def terrain_from_args(args):
    """The :class:`~snakejax.model.terrain.Terrain` the options describe (``ValueError`` naming
    the option on bad input)."""
    from ..model.terrain import make_terrain

    for flag in ("slope", "bump_height", "bump_width", "bump_density"):
        v = getattr(args, flag)
        if not math.isfinite(v):
            raise ValueError(f"--{flag.replace('_', '-')} must be finite, got {plain(v)}")
    if getattr(args, "terrains", 1) < 1:
        raise ValueError(f"--terrains must be a positive integer, got {plain(args.terrains)}")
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
        raise ValueError(f"--heading must be finite (degrees), got {plain(args.heading)}")
    return math.radians(args.heading)


def terrain_label(args) -> str:
    """A short description for titles and text output."""
    kind = terrain_kind(args)
    if kind == "bumps":
        k = getattr(args, "terrains", 1)
        seeds = f"seed {args.terrain_seed}" if k == 1 else f"seeds {args.terrain_seed}..{args.terrain_seed + k - 1}"
        return f"bumps H {args.bump_height:g} W {args.bump_width:g} ({seeds}), slope {args.slope:g}"
    return f"slope {args.slope:g}"


# -- the controller argument -------------------------------------------------------------------


def add_controller_argument(p) -> None:
    """The controller, the same in every command: positional or ``--controller``."""
    what = f"a preset ({', '.join(PRESETS)}) or a controller JSON file"
    p.add_argument("controller", nargs="?", default=None, help=f"the controller: {what} (or --controller)")
    p.add_argument("--controller", dest="controller_option", metavar="CONTROLLER", default=None,
                   help=f"the controller, as an option: {what} (default: the positional argument)")


def controller_from_args(args) -> str:
    """The controller named positionally or by ``--controller`` (``ValueError`` if neither or
    two different ones)."""
    pos, opt = args.controller, args.controller_option
    if pos is not None and opt is not None and pos != opt:
        raise ValueError(f"two controllers given: {pos} and --controller {opt}; give one")
    name = pos if pos is not None else opt
    if name is None:
        raise ValueError(f"no controller given: name one ({', '.join(PRESETS)} or a JSON file), "
                         "positionally or with --controller")
    return name


# -- output paths ------------------------------------------------------------------------------

_KERNEL_FS = ("/proc", "/sys", "/dev")


def check_out_folder(value, flag: str = "--out") -> pathlib.Path:
    """Check, before any work, that ``value`` can be (or is) a folder this process writes into;
    ``ValueError`` naming ``flag`` and the value as typed.  Returns it as a path."""
    path = pathlib.Path(value)
    _check_not_kernel_fs(path, value, flag)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {value}: is an existing file, not a folder")
    _check_writable_ancestor(path, value, flag)
    return path


def check_out_file(value, flag: str = "--out") -> pathlib.Path:
    """Check, before any work, that ``value`` can be written as a file."""
    path = pathlib.Path(value)
    _check_not_kernel_fs(path, value, flag)
    if path.is_dir():
        raise ValueError(f"{flag} {value}: is a folder, not a file name")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{flag} {value}: the file is not writable")
    _check_writable_ancestor(path.parent, value, flag)
    return path


def _check_not_kernel_fs(path: pathlib.Path, value, flag: str) -> None:
    resolved = str(path.expanduser().resolve())
    for root in _KERNEL_FS:
        if resolved == root or resolved.startswith(root + "/"):
            raise ValueError(f"{flag} {value}: is under {root}, a kernel file system, not a place for output")


def _check_writable_ancestor(path: pathlib.Path, value, flag: str) -> None:
    """The folder ``path`` (existing, or the nearest existing folder above it) must be writable."""
    p = path.expanduser().absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    if not p.is_dir():
        raise ValueError(f"{flag} {value}: {p} is a file, so no folder can be made under it")
    if not os.access(p, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {value}: {p} is not writable")
