"""Command-line entry point: ``snakejax <command> ...``.

Each command lives in its own module and exposes ``add_arguments(parser)`` and
``run(args) -> int``; this file only wires them together (imports are lazy so ``--help`` is
fast).
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "demo": ("snakejax.demo", "simulate a travelling-wave gait and write a side-view figure and a GIF"),
    "evaluate": ("snakejax.evaluate_cli", "score a controller (preset or JSON file) with the original's objective"),
    "train": ("snakejax.train", "learn a gait with batched simulated annealing (the main job)"),
    "animate": ("snakejax.animate", "render the gait GIF of a controller (preset or JSON file)"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="snakejax", description="Differentiable worm locomotion in JAX.")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        importlib.import_module(module).add_arguments(p)
    args = parser.parse_args(argv)
    module = importlib.import_module(COMMANDS[args.command][0])
    try:
        return int(module.run(args) or 0)
    except (ValueError, FileNotFoundError, FloatingPointError) as e:
        print(f"snakejax {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
