"""``snakejax evaluate``: score one controller with the original's objective.

    snakejax evaluate RUN_DIR [--nudges K] [--json]
    snakejax evaluate [--controller] lee2009|PATH.json [--slope S] [--friction MU] [--dt DT]
        [--terrain flat|slope|bumps --bump-height H --bump-width W --terrain-seed S --terrains K]
        [--heading DEG] [--body solid|permeable] [--march-time S --max-pause S --cycles N]
        [--nudges K [--nudge-scale 1e-6] [--nudge-seed 0] [--model-ranges shipped|none|name=lo:hi,...]]
        [--chaos K] [--json]

A ``snakejax train`` run folder is re-scored with the run's own plan (its ``config.json``): the
best controller's nominal score and its mean over the same fresh nudged copies the run re-scored
it on, which reproduces the expected speed ``train`` printed to the last bit (``--nudges K``
scores K other copies instead); no other scoring option applies to it.

For a controller, prints the score and diagnostics; with ``--json``, exactly one JSON object on stdout with
the keys ``controller, terrain, slope, friction, dt, n_steps, score, speed,
body_lengths_per_s, distance, time, max_roll_deg, lateral_drift, heading_error_deg,
pause_bend_deg, fell, blew_up, completed, physics, task, differs_from_file`` (speed in length units/s, drift in length units,
positive to the left of the heading).  With ``--terrains K`` (bump fields) these are means
over the K fields and ``"terrains"`` holds the per-field spread and the fraction of fields
whose final heading stays within 10° of the target.  A run
that blew up prints ``blew_up: true`` with ``score``, ``speed``, ``body_lengths_per_s`` and
``distance`` as ``null`` and exits with status 1.  A file that records the physics and task it
was made with (``physics``, ``task``) and is scored under others gets one ``note:`` line on
stderr naming each difference (``differs_from_file``); ``--body`` scores it on another body.  Bad input (unknown preset, missing or
corrupt file, invalid numbers) exits with status 2 and a message on stderr.

The objective is chaotic over its 15-s horizon, so one score is one draw: ``--nudges K``
also scores K copies of the controller whose weights are nudged by a relative
``--nudge-scale`` of each bound's range (Gaussian, seed ``--nudge-seed``) and reports their
mean, standard deviation, median and range under ``"nudged"`` (blown-up copies are counted
and left out of the statistics).  With ``--model-ranges`` every nudged copy also runs in its
own model variation drawn from the ranges (:class:`~snakejax.model.variation.ModelRanges`;
the same stream for the same ``--nudge-seed``): the expected speed over nudges and models.

``--chaos K`` measures how chaotic the gait is on this very objective
(:func:`snakejax.task.chaos.gait_chaos`, float64, the JAX engine, the first field): K random
start-state perturbations of the body's shape and velocities (attitude about horizontal axes,
base velocities, hinge angles and rates; position and heading are neutral) and K random
controller directions pushed through the rollout as tangents.  ``"chaos"`` holds the largest
finite-time Lyapunov exponent (1/s; negative: perturbations die out), the amplification
``exp(λ · horizon)``, and how much ‖∇ mean speed‖ grows from the first cycle to the horizon.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib

import numpy as np

from .defaults import BODIES, DEFAULT_DT, FRICTION, STIFFNESS, TRAIN
from .options import (
    add_controller_argument,
    add_terrain_arguments,
    controller_from_args,
    heading_from_args,
    on_off,
    plain,
    terrain_from_args,
    terrain_kind,
    terrain_label,
)

MAX_NUDGES = 2**20
MAX_CHAOS = 64
"""Most nudged copies one ``snakejax evaluate`` scores (they are held in memory at once)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_controller_argument(parser)
    add_terrain_arguments(parser)
    parser.add_argument("--friction", type=float, default=None, help=f"Coulomb friction coefficient (default {FRICTION:g})")
    parser.add_argument("--dt", type=float, default=DEFAULT_DT, help=f"simulation step in s (default {DEFAULT_DT:g})")
    parser.add_argument("--body", choices=BODIES, default=None,
                        help="score on this body instead of the file's: solid (non-adjacent segments collide, stops "
                             "hold) or permeable (default: the body the file records)")
    parser.add_argument("--relief-contact", type=on_off, default=None, metavar="on|off",
                        help="score with faces and edges feeling the terrain's relief (on) or the corners alone "
                             "(off) (default: what the file records)")
    parser.add_argument("--stiffness", type=float, default=None,
                        help=f"ground contact stiffness per point (normal and tangential) (default {STIFFNESS:g})")
    parser.add_argument("--march-time", type=float, default=TRAIN["march_time"],
                        help=f"march duration per cycle (s) (default {TRAIN['march_time']:g}, the original's)")
    parser.add_argument("--max-pause", type=float, default=TRAIN["max_pause"],
                        help=f"longest pause per cycle (s) (default {TRAIN['max_pause']:g}, the original's)")
    parser.add_argument("--cycles", type=int, default=TRAIN["n_cycles"],
                        help=f"march/pause cycles averaged (default {TRAIN['n_cycles']}, the original's)")
    parser.add_argument("--nudges", type=int, default=0,
                        help="also score K nudged copies and report their spread (chaos; default 0)")
    parser.add_argument("--nudge-scale", type=float, default=1e-6,
                        help="nudge std as a fraction of each bound's range (default 1e-6)")
    parser.add_argument("--nudge-seed", type=int, default=0, help="seed of the nudges")
    parser.add_argument("--model-ranges", default="none", metavar="RANGES",
                        help="run every nudged copy in its own model drawn from these ranges ('shipped', 'none' or "
                             "name=lo:hi,... over stiffness, damping, friction, mass, torque; default none)")
    parser.add_argument("--chaos", type=int, default=0, metavar="K",
                        help="also measure the gait's chaos from K random perturbations of the start state and K "
                             "controller directions: Lyapunov exponent, gradient growth (float64; default 0: off)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    from ..engine.distributed import add_arguments as add_process_arguments

    add_process_arguments(parser)


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import sys

    from ..control.files import physics_changes, physics_record, resolve_controller, task_record
    from ..engine.distributed import current
    from ..engine.distributed import shared_evaluate as evaluate  # each process scores its share
    from ..engine.evaluate import as_records
    from ..model.system import ContactParams
    from ..task.objective import ObjectiveConfig, horizon_steps

    target = controller_from_args(args)
    if pathlib.Path(target).is_dir():
        return _rescore_run(args, pathlib.Path(target))
    saved = resolve_controller(target)
    if args.body is not None:
        saved = dataclasses.replace(saved, spec=saved.spec.with_body(args.body))
    if args.relief_contact is not None:
        saved = dataclasses.replace(saved, spec=dataclasses.replace(saved.spec, relief_contact=args.relief_contact))
    if not math.isfinite(args.dt):
        raise ValueError(f"--dt must be finite, got {plain(args.dt)}")
    terrain = terrain_from_args(args)
    if args.dt <= 0:
        raise ValueError(f"--dt must be positive, got {plain(args.dt)}")
    if args.friction is not None and not (math.isfinite(args.friction) and args.friction >= 0):
        raise ValueError(f"--friction must be finite and >= 0, got {plain(args.friction)}")
    if not 0 <= args.nudges <= MAX_NUDGES:
        raise ValueError(f"--nudges must be in [0, {MAX_NUDGES:,}], got {args.nudges}")
    if not (math.isfinite(args.nudge_scale) and args.nudge_scale > 0):
        raise ValueError(f"--nudge-scale must be positive and finite, got {plain(args.nudge_scale)}")
    if not 0 <= args.chaos <= MAX_CHAOS:
        raise ValueError(f"--chaos must be in [0, {MAX_CHAOS}] directions, got {args.chaos}")
    if args.stiffness is not None and not (math.isfinite(args.stiffness) and args.stiffness > 0):
        raise ValueError(f"--stiffness must be positive and finite, got {plain(args.stiffness)}")
    from ..model.variation import ModelRanges

    ranges = ModelRanges.parse(args.model_ranges)
    if not ranges.is_nominal and not args.nudges:
        raise ValueError("--model-ranges varies the nudged copies: give --nudges K as well")
    friction = float(ContactParams().friction) if args.friction is None else args.friction
    stiffness = float(ContactParams().stiffness) if args.stiffness is None else args.stiffness
    for flag, v in (("--march-time", args.march_time), ("--max-pause", args.max_pause)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{flag} must be positive and finite (s), got {plain(v)}")
    if args.cycles < 1:
        raise ValueError(f"--cycles must be a positive integer, got {args.cycles}")
    from ..control.gait import GaitConfig

    config = ObjectiveConfig(gait=GaitConfig(march_time=args.march_time, max_pause=args.max_pause),
                             n_cycles=args.cycles, heading=heading_from_args(args))
    K = args.terrains
    ground = dict(terrain=terrain, terrains=K, friction=friction, dt=args.dt, config=config,
                  contact=ContactParams(stiffness=stiffness, friction=friction))
    kind = terrain_kind(args)
    bumps = (dict(height=args.bump_height, width=args.bump_width, density=args.bump_density,
                  first_seed=args.terrain_seed, fields=K) if kind == "bumps" else None)
    physics = physics_record(saved.spec, ground["contact"], args.dt)
    task = task_record(kind, args.slope, args.heading, config.gait.march_time, config.gait.max_pause,
                       config.n_cycles, bumps)
    changes = physics_changes(saved, physics, task)
    outcome = evaluate(saved.params, spec=saved.spec, layout=saved.layout, **ground)
    recs = as_records(outcome) if K > 1 else as_records(outcome)[:1]
    rec = _mean_record(recs)
    result = {
        "controller": saved.name,
        "terrain": terrain_label(args),
        "heading_deg": args.heading,
        "slope": args.slope,
        "friction": friction,
        "stiffness": stiffness,
        "dt": args.dt,
        "n_steps": horizon_steps(config, args.dt),
        "score": rec["score"],
        "speed": rec["speed"],
        "body_lengths_per_s": rec["body_lengths_per_s"],
        "distance": rec["distance"],
        "time": rec["time"],
        "max_roll_deg": None if rec["max_roll"] is None else float(np.degrees(rec["max_roll"])),
        "lateral_drift": rec["lateral_drift"],
        "heading_error_deg": None if rec["heading_error"] is None else float(np.degrees(rec["heading_error"])),
        "pause_bend_deg": None if rec["pause_bend"] is None else float(np.degrees(rec["pause_bend"])),
        "fell": rec["fell"],
        "blew_up": rec["blew_up"],
        "completed": rec["completed"],
        "physics": physics,
        "task": task,
        "differs_from_file": changes,
    }
    if K > 1:
        ok = [r for r in recs if not r["blew_up"]]
        sc = np.asarray([r["score"] for r in ok], float)
        he = np.degrees(np.asarray([r["heading_error"] for r in ok], float))
        result["terrains"] = {
            "count": K, "first_seed": args.terrain_seed, "blew_up": K - len(ok), "fell": sum(r["fell"] for r in ok),
            "score_mean": float(sc.mean()) if sc.size else None, "score_std": float(sc.std()) if sc.size else None,
            "heading_error_deg_std": float(he.std()) if he.size else None,
            "within_10deg": float(np.mean(np.abs(he) <= 10.0)) if he.size else None,
        }
    if args.nudges:
        lo, hi = saved.layout.bounds()
        rng = np.random.default_rng(args.nudge_seed)
        theta = np.asarray(saved.params, float)
        copies = np.clip(theta + args.nudge_scale * (hi - lo) * rng.standard_normal((args.nudges, theta.size)), lo, hi)
        factors = None if ranges.is_nominal else ranges.draw(np.random.default_rng([args.nudge_seed, 0x30DE1]),
                                                              args.nudges)
        nudged = evaluate(copies, spec=saved.spec, layout=saved.layout, variation=factors, **ground)
        blew, sc_all, fell = (np.asarray(x) for x in (nudged.blew_up, nudged.score, nudged.fell))
        if K > 1:  # a copy's score is its mean over the fields
            blew, sc_all, fell = blew.any(-1), sc_all.mean(-1), fell.any(-1)
        ok = ~blew
        sc = np.asarray(sc_all, float)[ok]
        result["nudged"] = {
            "count": int(args.nudges), "scale": args.nudge_scale, "seed": args.nudge_seed,
            "model_ranges": ranges.text(),
            "blew_up": int((~ok).sum()), "fell": int(fell[ok].sum()),
            "mean": float(sc.mean()) if sc.size else None, "std": float(sc.std()) if sc.size else None,
            "median": float(np.median(sc)) if sc.size else None,
            "min": float(sc.min()) if sc.size else None, "max": float(sc.max()) if sc.size else None,
        }
    if args.chaos and not result["blew_up"]:
        result["chaos"] = _chaos(saved, terrain, ground, args)
    if not current().is_main:  # a multi-process run: process 0 prints
        return 1 if result["blew_up"] else 0
    if changes:  # one line, so an old gait is never silently scored on a new body
        print(f"note: {saved.name or 'this controller'} was made under other physics or task: " + "; ".join(changes),
              file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"controller {result['controller']}  {result['terrain']}  friction {friction:g}  dt {args.dt:g} s")
        if result["blew_up"]:
            print(f"BLEW UP at t = {result['time']:.4g} s: not scored (try a smaller --dt)")
        else:
            print(
                f"score               {result['score']:.6g} length/s" + ("  (fell: scored 0)" if result["fell"] else "")
            )
            print(f"speed               {result['speed']:.6g} length/s")
            print(f"body lengths / s    {result['body_lengths_per_s']:.6g}")
            print(f"distance            {result['distance']:.6g} length")
            print(f"time                {result['time']:.6g} s")
            print(f"max roll            {result['max_roll_deg']:.3g} deg  (fell: {result['fell']})")
            print(f"lateral drift       {result['lateral_drift']:.4g} length  (heading {args.heading:g} deg)")
            print(f"heading error       {result['heading_error_deg']:.3g} deg")
            print(f"pause bend          {result['pause_bend_deg']:.3g} deg  (largest joint angle when a pause ended)")
            tr = result.get("terrains")
            if tr and tr["score_mean"] is not None:
                print(f"over {tr['count']} fields  score {tr['score_mean']:.4g} ± {tr['score_std']:.3g}  "
                      f"within 10 deg {100 * tr['within_10deg']:.0f} %  fell {tr['fell']}, blew up {tr['blew_up']}")
            if not result["completed"]:
                print("warning: the horizon ended before all cycles completed")
        nd = result.get("nudged")
        if nd and nd["mean"] is not None:
            models = "" if nd["model_ranges"] == "none" else f", models {nd['model_ranges']}"
            print(f"nudged ×{nd['count']} ({nd['scale']:g}{models})  mean {nd['mean']:.4g} ± {nd['std']:.3g}  median "
                  f"{nd['median']:.4g}  range [{nd['min']:.4g}, {nd['max']:.4g}]  fell {nd['fell']}, blew up {nd['blew_up']}")
        ch = result.get("chaos")
        if ch and not ch["blew_up"]:
            print(f"chaos ({ch['directions']} directions)  Lyapunov exponent {ch['lyapunov_per_s']:.3g} /s  "
                  f"(×{ch['amplification']:.3g} over {ch['horizon_s']:g} s)  ‖∇ mean speed‖ grows "
                  f"×{ch['gradient_growth']:.3g} from the first cycle to the horizon")
    return 1 if result["blew_up"] else 0


_RUN_ONLY = ("controller", "controller_option", "json", "nudges")


def _rescore_run(args: argparse.Namespace, run: pathlib.Path) -> int:
    """``snakejax evaluate RUN_DIR``: the run's closing re-score, with the run's plan."""
    add_arguments(parser := argparse.ArgumentParser(add_help=False))
    defaults = vars(parser.parse_args([run.as_posix()]))
    given = [k for k, v in vars(args).items() if k in defaults and k not in _RUN_ONLY and v != defaults[k]]
    if given:
        flags = ", ".join("--" + k.replace("_", "-") for k in given)
        raise ValueError(f"{run} is a run folder, re-scored with the run's own plan (its config.json): "
                         f"{flags} cannot change it (score {run / 'best_controller.json'} to use them)")
    from ..engine.distributed import current
    from ..train import TrainConfig, rescore_run

    if not 0 <= args.nudges <= MAX_NUDGES:
        raise ValueError(f"--nudges must be in [0, {MAX_NUDGES:,}], got {args.nudges}")
    config = TrainConfig.from_json(run / "config.json")
    expected = rescore_run(run, copies=args.nudges or (config.rescore or 16))
    if not current().is_main:
        return 0
    if args.json:
        print(json.dumps({"run_dir": str(run), "controller": str(run / "best_controller.json"), "expected": expected}))
    elif expected.get("valid_copies"):
        print(f"run folder {run}: the best controller, re-scored with the run's plan")
        print(f"expected speed (fresh re-score, {expected['valid_copies']}/{expected['copies']} nudged copies): "
              f"{expected['mean']:.4f} ± {expected['se']:.3f} length units/s (std {expected['std']:.3f}; "
              f"nominal {expected['nominal']:.4f})")
    else:
        print(f"run folder {run}: no nudged copy could be scored (all blew up); nominal {expected['nominal']:.4f}")
    return 0


def _mean_record(recs: list[dict]) -> dict:
    """One record from a candidate's per-field records: numeric fields averaged over the fields
    that did not blow up, flags or-ed (``completed`` and-ed); a single record is returned as is."""
    if len(recs) == 1:
        return recs[0]
    ok = [r for r in recs if not r["blew_up"]]
    out = {}
    for k in recs[0]:
        vals = [r[k] for r in recs]
        if isinstance(vals[0], bool):
            out[k] = all(vals) if k == "completed" else any(vals)
        else:
            good = [r[k] for r in ok if r[k] is not None]
            out[k] = float(np.mean(good)) if good else None
    if out["blew_up"]:
        out["score"] = out["surrogate"] = None
    return out


def _chaos(saved, terrain, ground, args) -> dict:
    """The ``"chaos"`` record of ``--chaos K`` (module doc), on the first field."""
    import jax
    import jax.numpy as jnp

    from ..engine.ground import ground_system
    from ..model.system import ContactParams
    from ..task.chaos import gait_chaos
    from ..task.objective import horizon_steps

    jax.config.update("jax_enable_x64", True)  # tangents grow by many orders of magnitude
    if getattr(terrain, "seeded", False) and np.ndim(terrain.seed) > 0:
        terrain = terrain.reseeded(jnp.asarray(np.asarray(terrain.seed).ravel()[0]))
    contact = ground.get("contact") or ContactParams()
    system = ground_system(saved.spec, contact, terrain, jnp.float64)
    every = 100
    n = -(-horizon_steps(ground["config"], args.dt) // every) * every
    r = gait_chaos(system, saved.params, args.dt, n, saved.layout, ground["config"], directions=args.chaos)
    return {"directions": int(args.chaos), "horizon_s": n * args.dt, "blew_up": r.blew_up,
            "lyapunov_per_s": r.lyapunov, "amplification": r.amplification, "gradient_growth": r.growth,
            "coordinates": "attitude (roll, pitch), base angular and linear velocity, hinge angles and rates"}
