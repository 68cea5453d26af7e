"""Command-line entry point: ``snakejax <command> ...``.

Each command lives in its own module and exposes ``add_arguments(parser)`` and
``run(args) -> int``; this file only wires them together (imports are lazy so ``--help`` is
fast).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

COMMANDS = {
    "demo": ("snakejax.cli.demo", "simulate a travelling-wave gait and write a side-view figure and a GIF"),
    "evaluate": ("snakejax.cli.evaluate", "score a controller (preset or JSON file) with the original's objective"),
    "train": ("snakejax.cli.train", "learn a gait with batched simulated annealing (the main job)"),
    "animate": ("snakejax.cli.animate", "render the gait GIF of a controller (preset or JSON file)"),
}


def _use_host_devices(n: int) -> None:
    """Split the CPU into ``n`` XLA host devices (one core each) before jax starts, so that
    batched evaluation shards its candidates over them (:mod:`snakejax.task.sharding`)."""
    if n < 1:
        raise ValueError(f"--devices must be >= 1, got {n}")
    if n == 1:
        return
    # XLA reads the flag when its CPU backend starts (first use, not ``import jax``).
    flags = os.environ.get("XLA_FLAGS", "")
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()
    import jax

    if len(jax.devices()) != n:
        raise ValueError(
            f"--devices {n}: jax already started with {len(jax.devices())} device(s); set "
            f"XLA_FLAGS=--xla_force_host_platform_device_count={n} before starting Python"
        )


def main(argv: list[str] | None = None) -> int:
    # --devices acts before any command module (and so jax) is imported.
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--devices", type=int, default=1)
    known, _ = pre.parse_known_args(sys.argv[1:] if argv is None else argv)
    try:
        _use_host_devices(known.devices)
    except ValueError as e:
        print(f"snakejax: error: {e}", file=sys.stderr)
        return 2
    parser = argparse.ArgumentParser(prog="snakejax", description="Differentiable worm locomotion in JAX.")
    parser.add_argument("--devices", type=int, default=1,
                        help="split the CPU into N host devices (one core each) and shard batches over them")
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
