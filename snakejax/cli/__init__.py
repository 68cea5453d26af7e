"""Command-line entry point: ``snakejax <command> ...``.

Each command lives in its own module and exposes ``add_arguments(parser)`` and
``run(args) -> int``; this file only wires them together.  The command modules import jax
only inside ``run``, so ``snakejax --help`` and ``snakejax <command> --help`` start fast.

Errors have one path: an ``OSError`` (a missing, unreadable or unwritable file, a busy run
folder) or a ``ValueError`` / ``FloatingPointError`` (bad input, a blown-up rollout) that
reaches :func:`main` prints one line ``snakejax <command>: error: ...`` on stderr and returns
2, with no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from .options import HelpFormatter

COMMANDS = {
    "demo": ("snakejax.cli.demo", "simulate a travelling-wave gait and write a side-view figure and a GIF"),
    "evaluate": ("snakejax.cli.evaluate", "score a controller (preset or JSON file) with the original's objective"),
    "train": ("snakejax.cli.train", "learn a gait with batched simulated annealing (the main job)"),
    "animate": ("snakejax.cli.animate", "render the gait GIF of a controller (preset or JSON file)"),
    "view": ("snakejax.cli.view", "write an interactive 3D view of a gait: one self-contained HTML page"),
    "sweep": ("snakejax.cli.sweep", "grid or random sweeps of training plans on a Dask cluster"),
}

ERRORS = (OSError, ValueError, FloatingPointError)
"""What :func:`main` reports as one line and exit status 2 (``FileNotFoundError``,
``PermissionError``, ``FileExistsError``, ``NotADirectoryError`` are ``OSError``\\ s)."""


def version() -> str:
    """The installed package's version (its metadata), else ``snakejax.__version__``."""
    from importlib import metadata

    try:
        return metadata.version("snakejax")
    except metadata.PackageNotFoundError:
        from .. import __version__

        return __version__


def _use_host_devices(n: int) -> None:
    """Split the CPU into ``n`` XLA host devices (one core each) before jax starts, so that
    batched evaluation shards its candidates over them (:mod:`snakejax.engine.sharding`)."""
    if n < 1:
        raise ValueError(f"--devices must be >= 1, got {n}")
    if n == 1:
        return
    # XLA reads the flag when its CPU backend starts (first use, not ``import jax``).
    flags = os.environ.get("XLA_FLAGS", "")
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def _check_host_devices(n: int) -> None:
    """This process has the ``n`` devices of ``--devices`` (checked once a multi-process run
    is joined: that must come before jax's backend starts)."""
    if n <= 1:
        return
    import jax

    if len(jax.local_devices()) != n:
        raise ValueError(
            f"--devices {n}: jax already started with {len(jax.local_devices())} device(s); set "
            f"XLA_FLAGS=--xla_force_host_platform_device_count={n} before starting Python"
        )


def build_parser() -> argparse.ArgumentParser:
    """The ``snakejax`` parser with every command's options (imports no jax)."""
    parser = argparse.ArgumentParser(prog="snakejax", description="Differentiable worm locomotion in JAX.",
                                     formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"snakejax {version()}")
    parser.add_argument("--devices", type=int, default=1,
                        help="split the CPU into N host devices (one core each) and shard batches over them")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text, formatter_class=HelpFormatter)
        importlib.import_module(module).add_arguments(p)
    return parser


def one_line(e: BaseException) -> str:
    """An exception as one line: an ``OSError`` as ``path: reason``, newlines folded."""
    if isinstance(e, OSError) and e.strerror and len(e.args) > 1:
        text = f"{e.filename}: {e.strerror}" if e.filename is not None else e.strerror
    else:
        text = str(e) or type(e).__name__
    return " ".join(text.split())


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # --devices acts before any command module (and so jax) is imported.
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--devices", type=int, default=1)
    known, _ = pre.parse_known_args(argv)
    try:
        _use_host_devices(known.devices)
    except ValueError as e:
        print(f"snakejax: error: {one_line(e)}", file=sys.stderr)
        return 2
    args = build_parser().parse_args(argv)
    module = importlib.import_module(COMMANDS[args.command][0])
    from ..engine.distributed import joined

    try:
        with joined(args):  # a multi-process run (train, evaluate): --coordinator ..., or the environment
            _check_host_devices(known.devices)
            return int(module.run(args) or 0)
    except ERRORS as e:
        print(f"snakejax {args.command}: error: {one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        hint = f"; {e}" if str(e) else ""
        print(f"snakejax {args.command}: interrupted{hint}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
