"""``snakejax train``: the command-line face of :mod:`snakejax.train` (flags → :class:`TrainConfig`).

Every training flag defaults to None, so the command knows which were typed: a new run fills
the rest from :data:`snakejax.cli.defaults.TRAIN` (the help shows them), and ``--resume RUN``
refuses a typed flag that differs from the run's ``config.json`` — except ``--iterations N``,
which sets how many iterations the resumed run ends with (more extends it).
"""

from __future__ import annotations

import json
import math
import pathlib

from .defaults import AGGREGATES, BODIES, FAMILIES, FRICTION, SHIPPED_RANGES, STRATEGIES, TRAIN
from .options import (
    add_terrain_arguments,
    check_out_folder,
    comma_list,
    fill_terrain_defaults,
    on_off,
    plain,
    terrain_from_args,
    terrain_kind,
)

# flag dest -> TrainConfig field, for the flags that map one to one
FIELDS = {
    "population": "population", "iterations": "iterations", "seed": "seed", "joints": "joints", "steer": "steer",
    "family": "family", "model_ranges": "model_ranges", "body": "body", "relief_contact": "relief_contact",
    "heading_penalty": "heading_penalty", "aggregate": "aggregate", "friction": "friction", "dt": "dt",
    "strategy": "strategy", "neighbour_scale": "neighbour_scale", "r0": "r0", "cooling": "cooling", "replicas": "replicas",
    "replica_noise": "replica_noise", "march_time": "march_time", "max_pause": "max_pause", "cycles": "n_cycles",
    "dtype": "dtype", "sigma0": "sigma0", "rescore": "rescore", "bump_height": "bump_height", "bump_width": "bump_width", "bump_density": "bump_density",
    "terrains": "terrains", "terrain_seed": "terrain_seed", "heading": "heading_deg",
}
ARTIFACTS_NOTE = (
    "one rollout is one draw of a chaotic objective, and a search keeps its luckiest draws; "
    "the mean over fresh nudged copies is the speed to expect"
)


def add_arguments(p):
    d = TRAIN
    p.add_argument("--population", type=int, default=None, help=f"candidates per iteration (default {d['population']})")
    p.add_argument("--iterations", type=int, default=None,
                   help=f"iterations (default {d['iterations']}); with --resume, the iterations the run ends with")
    p.add_argument("--seed", type=int, default=None, help=f"random seed of the search (default {d['seed']})")
    p.add_argument("--out", default=None, help="run folder (default runs/train-seed<S>)")
    add_terrain_arguments(p, slope=d["slope"], unset=True)
    p.add_argument("--joints", default=None, metavar="PATTERN",
                   help="hinge pattern: pitch (the original's worm), pitch-yaw (alternating pitch/yaw: 2 yaw muscles) "
                        "or yaw-at:J,K,... (pitch hinges but yaw hinges at joints J, K, ..., 0-8; one yaw muscle "
                        f"each, at most 2) (default {d['joints']})")
    p.add_argument("--family", choices=FAMILIES, default=None,
                   help="controller family: the original's 3 muscles x N tents + period; one muscle per joint "
                        "x N tents + period; a travelling wave (one profile, a phase lag per joint, period); "
                        "pitch-wave: the wave on the pitch joints of a worm with yaw joints, its yaw joints moved by "
                        "--steer's feedback alone "
                        f"(default {d['family']})")
    p.add_argument("--body", choices=BODIES, default=None,
                   help="the worm's body: solid (non-adjacent segments collide, stops hold; needs --dt <= 0.001) or "
                        f"permeable (segments pass through each other, soft stops) (default {d['body']})")
    p.add_argument("--relief-contact", default=None, type=on_off, metavar="on|off",
                   help="faces and edges feel the terrain's relief (a contact probe at every bump peak under a "
                        "segment; nothing changes on flat ground) or only the corners touch "
                        f"(default {'on' if d['relief_contact'] else 'off'})")
    p.add_argument("--model-ranges", default=None, metavar="RANGES",
                   help="run every copy in its own model drawn from these ranges of factors on ground stiffness "
                        "(log-uniform), damping (on sqrt(stiffness factor)), friction, segment mass and torque: "
                        f"'shipped' ({SHIPPED_RANGES}: gaits that hold on soft ground such as MuJoCo's default "
                        "contact), 'none', or "
                        f"name=lo:hi,... (no extra cost) (default {d['model_ranges']})")
    p.add_argument("--steer", action="store_true", default=None,
                   help="closed-loop steering: heading feedback on the yaw muscles, gains learned (needs pitch-yaw; "
                        "default off)")
    p.add_argument("--heading-penalty", type=float, default=None,
                   help="score minus this × |final heading error| (length/s per rad; default 0, the original's)")
    p.add_argument("--slopes", type=str, default=None,
                   help="comma-separated slope ratios to train on at once (overrides --slope), e.g. 0,0.1,0.2 "
                        "(default: --slope alone)")
    p.add_argument("--aggregate", choices=AGGREGATES, default=None,
                   help=f"combine the slopes' scores by their mean or their minimum (worst case) "
                        f"(default {d['aggregate']})")
    p.add_argument("--friction", type=float, default=None, help=f"Coulomb friction coefficient (default {FRICTION:g})")
    p.add_argument("--dt", type=float, default=None, help=f"simulation step in s (default {d['dt']:g})")
    p.add_argument("--strategy", choices=STRATEGIES, default=None,
                   help="search: the original's restart annealing, Metropolis chains, or an evosax evolution "
                        f"strategy (cma-es, snes; needs the evo extra) (default {d['strategy']})")
    p.add_argument("--sigma0", type=float, default=None,
                   help=f"evolution strategies' initial step, a fraction of each bound's range (default {d['sigma0']:g})")
    p.add_argument("--neighbour-scale", type=float, default=None,
                   help=f"neighbour step std as a fraction of each bound's range (default {d['neighbour_scale']:g})")
    p.add_argument("--init", metavar="CONTROLLER", default=None,
                   help="warm start: begin the search at this controller (a preset or a controller JSON file of the "
                        "same --family, --joints and --steer), e.g. to make a gait robust with --model-ranges shipped "
                        "(default: anywhere in the box)")
    p.add_argument("--r0", type=float, default=None,
                   help="annealing's initial exploration factor: the chance a candidate is drawn anywhere in the box "
                        f"rather than near the best (default {d['r0']:g}, the original's)")
    p.add_argument("--cooling", type=float, default=None,
                   help=f"exploration factor r times this each iteration (default {d['cooling']:g})")
    p.add_argument("--replicas", type=int, default=None,
                   help="score each candidate as the mean of R copies, itself and R-1 nudged (the expected speed, "
                        f"robust to chaos; R× cost; 1: the original's nominal search) (default {d['replicas']})")
    p.add_argument("--rescore", type=int, default=None,
                   help="re-score the best on this many fresh nudged copies at the end: the expected speed reported "
                        f"(0: none) (default {d['rescore']})")
    p.add_argument("--replica-noise", type=float, default=None,
                   help=f"std of the replicas' parameter nudges, as a fraction of each bound's range "
                        f"(default {d['replica_noise']:g})")
    p.add_argument("--march-time", type=float, default=None,
                   help=f"march duration per cycle (s) (default {d['march_time']:g})")
    p.add_argument("--max-pause", type=float, default=None,
                   help=f"longest pause per cycle (s) (default {d['max_pause']:g})")
    p.add_argument("--cycles", type=int, default=None,
                   help=f"march/pause cycles averaged (default {d['n_cycles']}, the original's)")
    p.add_argument("--dtype", choices=["float32", "float64"], default=None, help=f"precision (default {d['dtype']})")
    p.add_argument("--resume", metavar="RUN", default=None,
                   help="continue a run folder with its own settings (default: start a new run)")
    p.add_argument("--no-figures", action="store_true", help="skip figures and the GIF")
    p.add_argument("--json", action="store_true", help="print a final JSON object instead of progress and a summary")
    from ..engine.distributed import add_arguments as add_process_arguments

    add_process_arguments(p)


def run(args) -> int:
    if args.resume:
        out, config = _resume_config(args)
    else:
        out = check_out_folder(args.out or f"runs/train-seed{args.seed or TRAIN['seed']}")
        _enable_x64(args.dtype or TRAIN["dtype"])
        config = _new_config(args)
    from ..train import train

    try:
        summary = train(config, out, resume=bool(args.resume), progress=not args.json, figures=not args.no_figures,
                        iterations=args.iterations if args.resume else None)
    except KeyboardInterrupt:
        raise KeyboardInterrupt(f"continue with: snakejax train --resume {out}") from None
    except ValueError as e:  # e.g. the annealing schedule's own checks, made when the run starts
        raise ValueError(_as_flag(str(e))) from None
    from ..engine.distributed import current

    if not current().is_main:  # a multi-process run: process 0 prints
        return 0
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k != "config"}))
        return 0
    print(f"run folder: {summary['run_dir']}")
    what = (f"mean of {summary['config']['replicas']} copies" if summary["objective"] == "expected"
            else "one nominal rollout")
    se = summary.get("best_se")
    print(f"best score in the search: {summary['best_speed']:.4f}"
          f"{f' ± {se:.3f}' if se is not None and math.isfinite(se) else ''} length units/s ({what}) "
          f"after {summary['iterations']} iterations")
    ex = summary.get("expected")
    if ex:
        print(f"expected speed (fresh re-score, {ex['valid_copies']}/{ex['copies']} nudged copies): "
              f"{ex['mean']:.4f} ± {ex['se']:.3f} length units/s (std {ex['std']:.3f}; nominal {ex['nominal']:.4f})")
    print("wrote:")
    for path in summary["artifacts"]:
        print(f"  {path}")
    print("re-score the best with the run's plan (the same copies: the same expected speed, to the last bit):")
    print(f"  snakejax evaluate {summary['run_dir']}")
    print("score the controller file on the run's task, on other copies (add flags to change the task):")
    print(f"  {evaluate_command(summary['best_controller'], summary['config'])}")
    print(f"note: {ARTIFACTS_NOTE}.")
    return 0


def evaluate_command(controller: str, config: dict, nudges: int = 16) -> str:
    """The ``snakejax evaluate`` command that scores ``controller`` on the run's task (ground,
    friction, dt, heading, gait timing) with ``nudges`` copies at the run's nudge scale and model
    ranges."""
    parts = ["snakejax", "evaluate", str(controller), "--nudges", str(nudges),
             "--nudge-scale", plain(config["replica_noise"])]
    if config.get("model_ranges", "none") != "none":
        parts += ["--model-ranges", str(config["model_ranges"])]
    if config["slope"] != 0.0:
        parts += ["--slope", plain(config["slope"])]
    if config["terrain"] == "bumps":
        parts += ["--terrain", "bumps"]
        for key in ("bump_height", "bump_width", "bump_density", "terrain_seed", "terrains"):
            if config[key] != TRAIN[key]:
                parts += [f"--{key.replace('_', '-')}", plain(config[key])]
    for key, flag in (("friction", "--friction"), ("dt", "--dt"), ("heading_deg", "--heading"),
                      ("march_time", "--march-time"), ("max_pause", "--max-pause"), ("n_cycles", "--cycles")):
        if config[key] != TRAIN[key]:
            parts += [flag, plain(config[key])]
    return " ".join(parts)


def _new_config(args):
    fill_terrain_defaults(args, TRAIN["slope"])
    for dest, field in FIELDS.items():
        if getattr(args, dest) is None:
            setattr(args, dest, TRAIN[field])
    slopes = [args.slope] if args.slopes is None else comma_list(args.slopes, "--slopes")
    flag = "--slope" if args.slopes is None else "--slopes"
    if not (math.isfinite(args.friction) and args.friction >= 0):
        raise ValueError(f"--friction must be finite and >= 0, got {plain(args.friction)}")
    for s in slopes:
        if math.isfinite(s) and abs(s) > args.friction:
            raise ValueError(
                f"{flag} {plain(s)}: steeper than the friction cone (--friction {plain(args.friction)}): "
                f"on a slope ratio beyond the friction coefficient the worm cannot stand, it slides; "
                f"use |slope| <= {plain(args.friction)}")
    terrain_from_args(args)  # option errors name the flag
    kind = terrain_kind(args)
    from ..train import TrainConfig

    try:
        return _config(TrainConfig, args, kind, slopes)
    except ValueError as e:  # name the flag the user typed, not the config field
        raise ValueError(_as_flag(str(e))) from None


# TrainConfig field -> the flag that sets it (where the two differ only by spelling, the
# flag is "--" + the field with dashes).
_FIELD_FLAG = {"heading_deg": "--heading", "n_cycles": "--cycles", "extra_slopes": "--slopes"}


def _as_flag(message: str) -> str:
    """Rewrite a message that starts with a TrainConfig field name to start with its flag."""
    import dataclasses

    from ..train import TrainConfig

    for f in sorted((f.name for f in dataclasses.fields(TrainConfig)), key=len, reverse=True):
        for prefix in (f"TrainConfig.{f} ", f"AnnealConfig.{f} ", f"{f} "):
            if message.startswith(prefix):
                flag = _FIELD_FLAG.get(f, "--" + f.replace("_", "-"))
                return flag + " " + message[len(prefix):]
    return message


def _config(TrainConfig, args, kind, slopes):
    config = TrainConfig(
        terrain="flat" if kind == "slope" else kind,
        slope=slopes[0],
        extra_slopes=tuple(slopes[1:]),
        **{field: getattr(args, dest) for dest, field in FIELDS.items()},
    )
    if args.init is None:
        return config
    import dataclasses

    return dataclasses.replace(config, init=tuple(float(x) for x in _init_params(args.init, config)))


def _same_physics(spec, config):
    """``spec`` with this run's body and relief contact: a gait made under other physics is a
    valid start (its parameters mean the same)."""
    import dataclasses

    return dataclasses.replace(spec.with_body(config.body), relief_contact=config.relief_contact)


def _init_params(name: str, config):
    """The parameters of ``--init`` controller ``name``; ``ValueError`` unless it is of the
    run's controller family, worm and steering (a gait made under other physics, another body or
    relief contact, is a valid start: its parameters mean the same on this run's)."""
    from ..control.files import resolve_controller

    saved = resolve_controller(name)
    want = config.layout()
    if (saved.layout.wave != want.wave or saved.layout.n_muscles != want.n_muscles
            or saved.layout.silent_muscles != want.silent_muscles
            or tuple(saved.layout.steer_muscles) != tuple(want.steer_muscles)
            or _same_physics(saved.spec, config) != config.worm_spec()):
        raise ValueError(
            f"--init {name}: a {saved.layout.n_params}-parameter {'wave' if saved.layout.wave else 'tent'} controller "
            f"for {saved.spec.n_muscles} muscles{' with steering' if saved.layout.steer_muscles else ''}; this run "
            f"(--family {config.family} --joints {config.joints}{' --steer' if config.steer else ''}) needs "
            f"{want.n_params} parameters of its own layout")
    if saved.layout.n_nodes != want.n_nodes:
        raise ValueError(f"--init {name}: {saved.layout.n_nodes} tents per muscle, this run has {want.n_nodes}")
    return saved.params


def _resume_config(args):
    """The run folder of a ``--resume`` (and None: the run's config.json is the config);
    ``ValueError`` naming the first typed flag that differs from the run's ``config.json``."""
    from ..train import check_run_folder

    run_dir = check_run_folder(args.resume, "--resume")
    if args.out is not None and pathlib.Path(args.out).resolve() != run_dir.resolve():
        raise ValueError(f"--out {args.out}: a resumed run stays in its folder (--resume {args.resume}); drop --out")
    try:
        saved = json.loads((run_dir / "config.json").read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"--resume {args.resume}: corrupt config.json ({e})") from None
    if not isinstance(saved, dict):
        raise ValueError(f"--resume {args.resume}: config.json is not a snakejax TrainConfig")
    saved = {**TRAIN, **saved}  # fields added after the run was written hold their defaults
    for flag, typed, theirs in _typed_settings(args, saved):
        if typed != theirs:
            raise ValueError(
                f"--resume {args.resume}: {flag} {_show(typed)} differs from the run's {_show(theirs)} "
                f"(a resumed run keeps its settings; only --iterations may change)")
    if args.iterations is not None and args.iterations < 1:
        raise ValueError(f"--iterations must be a positive integer, got {args.iterations}")
    _enable_x64(saved["dtype"])
    return run_dir, None


def _typed_settings(args, saved: dict):
    """(flag, value typed, the run's value) for each training flag typed (but --iterations)."""
    for dest, field in FIELDS.items():
        v = getattr(args, dest)
        if v is None or dest == "iterations":
            continue
        theirs = saved[field]
        if isinstance(v, float) and isinstance(theirs, (int, float)) and not isinstance(theirs, bool):
            theirs = float(theirs)
        yield "--" + dest.replace("_", "-"), v, theirs
    theirs = [float(saved["slope"]), *(float(s) for s in saved["extra_slopes"])]
    if args.slopes is not None:
        yield "--slopes", comma_list(args.slopes, "--slopes"), theirs
    elif args.slope is not None:
        yield "--slope", [args.slope], theirs
    if args.terrain is not None:
        yield "--terrain", "flat" if args.terrain == "slope" else args.terrain, saved["terrain"]
    if args.init is not None:
        from ..train import TrainConfig

        typed = [float(x) for x in _init_params(args.init, TrainConfig.from_dict(saved, f"--resume {args.resume}"))]
        same = typed == [float(x) for x in saved["init"]]
        yield "--init", args.init, args.init if same else ("warm start" if saved["init"] else "start anywhere in the box")


def _show(v) -> str:
    if isinstance(v, bool):
        return "on" if v else "off"
    if isinstance(v, (list, tuple)):
        return ",".join(plain(x) for x in v)
    return plain(v)


def _enable_x64(dtype) -> None:
    if dtype == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)
