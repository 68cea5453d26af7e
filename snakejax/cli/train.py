"""``snakejax train``: the command-line face of :mod:`snakejax.train` (flags → :class:`TrainConfig`)."""

from __future__ import annotations

import json
import pathlib

import jax

from ..train import AGGREGATES, STRATEGIES, TrainConfig, train
from .options import add_terrain_arguments, terrain_from_args, terrain_kind


def add_arguments(p):
    d = TrainConfig()
    p.add_argument("--population", type=int, default=d.population, help=f"candidates per iteration (default {d.population})")
    p.add_argument("--iterations", type=int, default=d.iterations, help=f"iterations (default {d.iterations})")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", default=None, help="run folder (default runs/train-seed<S>)")
    add_terrain_arguments(p, slope=d.slope)
    p.add_argument("--joints", choices=("pitch", "pitch-yaw"), default=d.joints,
                   help="hinge pattern: the original's pitch-only worm, or alternating pitch/yaw (2 yaw muscles)")
    p.add_argument("--steer", action="store_true",
                   help="closed-loop steering: heading feedback on the yaw muscles, gains learned (needs pitch-yaw)")
    p.add_argument("--heading-penalty", type=float, default=d.heading_penalty,
                   help="score minus this × |final heading error| (length/s per rad; default 0, the original's)")
    p.add_argument("--slopes", type=str, default=None,
                   help="comma-separated slope ratios to train on at once (overrides --slope), e.g. 0,0.1,0.2")
    p.add_argument("--aggregate", choices=AGGREGATES, default=d.aggregate,
                   help="combine the slopes' scores by their mean or their minimum (worst case)")
    p.add_argument("--friction", type=float, default=d.friction)
    p.add_argument("--dt", type=float, default=d.dt)
    p.add_argument("--strategy", choices=sorted(STRATEGIES), default=d.strategy)
    p.add_argument("--neighbour-scale", type=float, default=d.neighbour_scale)
    p.add_argument("--cooling", type=float, default=d.cooling)
    p.add_argument("--replicas", type=int, default=d.replicas,
                   help="score each candidate as the mean of R nudged copies (robust to chaos; R× cost)")
    p.add_argument("--replica-noise", type=float, default=d.replica_noise,
                   help="std of the replicas' parameter nudges, as a fraction of each bound's range")
    p.add_argument("--march-time", type=float, default=d.march_time, help="march duration per cycle (s)")
    p.add_argument("--max-pause", type=float, default=d.max_pause, help="longest pause per cycle (s)")
    p.add_argument("--cycles", type=int, default=d.n_cycles, help="march/pause cycles averaged (original: 3)")
    p.add_argument("--dtype", choices=["float32", "float64"], default=d.dtype)
    p.add_argument("--resume", metavar="RUN", default=None, help="continue an interrupted run folder")
    p.add_argument("--no-figures", action="store_true", help="skip figures and the GIF")
    p.add_argument("--json", action="store_true", help="print a final JSON object")


def run(args) -> int:
    if args.dtype == "float64" or (args.resume and _resume_dtype(args.resume) == "float64"):
        jax.config.update("jax_enable_x64", True)
    if args.resume:
        out = pathlib.Path(args.resume)
        config = None
    else:
        slopes = [args.slope] if args.slopes is None else _parse_floats(args.slopes, "--slopes")
        terrain_from_args(args)  # option errors name the flag
        kind = terrain_kind(args)
        config = TrainConfig(
            terrain="flat" if kind == "slope" else kind,
            bump_height=args.bump_height,
            bump_width=args.bump_width,
            bump_density=args.bump_density,
            terrains=args.terrains,
            terrain_seed=args.terrain_seed,
            joints=args.joints,
            steer=args.steer,
            heading_deg=args.heading,
            heading_penalty=args.heading_penalty,
            strategy=args.strategy,
            population=args.population,
            iterations=args.iterations,
            seed=args.seed,
            slope=slopes[0],
            extra_slopes=tuple(slopes[1:]),
            aggregate=args.aggregate,
            replicas=args.replicas,
            replica_noise=args.replica_noise,
            friction=args.friction,
            dt=args.dt,
            neighbour_scale=args.neighbour_scale,
            cooling=args.cooling,
            march_time=args.march_time,
            max_pause=args.max_pause,
            n_cycles=args.cycles,
            dtype=args.dtype,
        )
        out = pathlib.Path(args.out or f"runs/train-seed{args.seed}")
    summary = train(config or TrainConfig(), out, resume=bool(args.resume), progress=not args.json, figures=not args.no_figures)
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k != "config"}))
    else:
        print(f"run folder: {summary['run_dir']}")
        print(f"best speed: {summary['best_speed']:.4f} length units/s ({summary['best_body_lengths_per_s']:.4f} body lengths/s)")
    return 0


def _parse_floats(text: str, flag: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{flag} must be comma-separated numbers, got {text!r}") from None
    if not vals:
        raise ValueError(f"{flag} is empty")
    return vals


def _resume_dtype(run_dir) -> str | None:
    try:
        return json.loads((pathlib.Path(run_dir) / "config.json").read_text()).get("dtype")
    except Exception:
        return None
