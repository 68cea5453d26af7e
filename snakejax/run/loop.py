"""The run: train (or resume) into a run folder, and re-score a finished run.

A run folder holds::

    config.json            the TrainConfig, the run's plan (resume and re-scoring read it back)
    checkpoint.npz         the strategy's state + history after the last finished iteration
    history.csv            one row per iteration (best, population mean/spread, r, budget, wall time)
    best_controller.json   the best controller (the format ``snakejax evaluate`` reads)
    learning_curve.png     best and population scores vs iteration
    controls.png           the muscles' torque over one period
    gait.png               side-view snapshots and centre-of-mass advance of the best gait
    gait.gif               animation of the best gait
    view.html              the interactive 3D page of the best gait (:mod:`snakejax.viz.view`)
    summary.json           final numbers and the plan

Resuming (``resume=True``, ``--resume RUN``) continues from the checkpoint.  Every random draw is
keyed by (seed, iteration) and no schedule depends on the total, so a run that was killed and
resumed ends with exactly the result of an uninterrupted run, and a run resumed with more
iterations ends exactly as a run asked for that many from the start.  The folder is locked and
every file written atomically (:mod:`snakejax.run.folder`).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import pathlib
import time

import numpy as np

from ..control.files import controller_to_dict
from ..engine import distributed
from .checkpoint import load_checkpoint, save_checkpoint, write_history
from .folder import check_run_folder, lock_run_folder, write_atomic
from .plan import TrainConfig, _scalar
from .progress import Progress
from .trainer import Trainer

ARTIFACTS = ("config.json", "checkpoint.npz", "history.csv", "best_controller.json", "learning_curve.png",
             "controls.png", "gait.png", "gait.gif", "view.html", "summary.json")
FIGURES = ("learning_curve.png", "controls.png", "gait.png", "gait.gif", "view.html")


def train(config: TrainConfig | None, out, resume: bool = False, progress: bool = True, figures: bool = True,
          iterations: int | None = None) -> dict:
    """Run (or resume) training into the folder ``out``; returns the summary dict.

    The folder is locked for the whole run (:func:`lock_run_folder`): a second run into it
    raises :class:`RunFolderBusy` naming the holder's pid.  A new run refuses a folder that
    already holds one.  With ``resume`` the settings are the folder's ``config.json`` (``config``
    is not used; it may be None) and ``iterations``, if given, is how many iterations the run
    ends with: at least those done; more extend it, to exactly what a run asked for that many
    from the start gives.  The summary's ``artifacts`` lists the files written.
    """
    out = pathlib.Path(out)
    main = distributed.current().is_main  # only process 0 of a multi-process run writes (or locks) the folder
    if resume:
        check_run_folder(out)
    else:
        if config is None:
            raise ValueError("a new run needs a TrainConfig")
        if out.exists() and not out.is_dir():
            raise NotADirectoryError(f"{out} is a file, not a run folder")
        if main:
            out.mkdir(parents=True, exist_ok=True)
    if iterations is not None:
        if not resume:
            raise ValueError("iterations= extends a resumed run; a new run takes config.iterations")
        iterations = _scalar("iterations", "int", iterations)
        if iterations < 1:
            raise ValueError(f"iterations must be a positive integer, got {iterations}")
    with lock_run_folder(out) if main else contextlib.nullcontext():
        return _train(config, out, resume, progress and main, figures and main, iterations)


def _train(config, out: pathlib.Path, resume: bool, progress: bool, figures: bool, iterations) -> dict:
    ckpt = out / "checkpoint.npz"
    written: list[str] = []
    if resume:
        saved = TrainConfig.from_json(out / "config.json")
    elif ckpt.exists():
        raise ValueError(f"{out} already holds a run; use --resume {out} or choose another --out")
    else:
        saved = config
        saved.to_json(out / "config.json")
        written.append("config.json")
    trainer = Trainer(saved)
    state = trainer.init_state()
    history: list[dict] = []
    if resume and ckpt.exists():
        state, history = load_checkpoint(ckpt, saved, state)
        if history:
            trainer.best_se = history[-1]["best_se"]
    done = int(state.iteration)
    distributed.agree(f"{saved.digest()} {done}", "the run's settings and iterations done")
    target = saved.iterations if iterations is None else iterations
    if target < done:
        raise ValueError(f"{out} has done {done} iterations; it cannot end at --iterations {target} (give >= {done})")
    if target != saved.iterations:
        config = dataclasses.replace(saved, iterations=target)
        config.to_json(out / "config.json")
        written.append("config.json")
    else:
        config = saved
    bar = Progress(config.iterations, progress)
    if done < config.iterations:
        bar.say(f"compiling... (iteration {done + 1} of {config.iterations} includes the one-time compile)")
    t_prev = history[-1]["wall_time"] if history else 0.0
    while int(state.iteration) < config.iterations:
        t0 = time.perf_counter()
        state, row = trainer.iterate(state)
        elapsed = time.perf_counter() - t0
        row["wall_time"] = t_prev + elapsed
        t_prev = row["wall_time"]
        history.append(row)
        save_checkpoint(ckpt, config, state, history)
        write_history(out / "history.csv", history)
        bar.update(row, elapsed, config.population)
    bar.close()
    write_history(out / "history.csv", history)
    written += ["checkpoint.npz"] if done < config.iterations else []
    written.append("history.csv")
    best = np.asarray(state.best_params, np.float64)
    best = np.clip(best, *trainer.layout.bounds())
    expected = None
    if config.rescore:
        bar.say(f"re-scoring the best on {config.rescore} fresh nudged copies...")
        expected = trainer.rescore(best)
    controller = controller_to_dict(best, trainer.layout, trainer.spec, name=f"train-seed{config.seed}",
                                    physics=config.physics_record(trainer.spec), task=config.task_record())
    write_atomic(out / "best_controller.json", (json.dumps(controller, indent=2) + "\n").encode())
    written.append("best_controller.json")
    if figures:
        from ..viz import figures as fig

        bar.say("writing figures and GIF...")
        fig.learning_curve(history, out / "learning_curve.png")
        fig.control_functions(best, trainer.layout, out / "controls.png")
        fig.gait_artifacts(best, trainer.layout, trainer.spec, trainer.objective, config, out)
        from ..viz.view import write_view
        write_view(out, out / "view.html")  # the interactive 3D page of the best gait
        written += list(FIGURES)
    written.append("summary.json")
    summary = dict(
        run_dir=str(out),
        best_speed=float(state.best_score),
        best_se=trainer.best_se,
        objective="expected" if config.replicas > 1 else "nominal",
        expected=expected,
        best_body_lengths_per_s=float(state.best_score) / trainer.spec.length,
        best_controller=str(out / "best_controller.json"),
        iterations=int(state.iteration),
        evaluations=int(state.evaluations),
        sim_steps=int(state.evaluations) * trainer.steps_per_candidate,
        wall_time=t_prev,
        artifacts=[str(out / name) for name in ARTIFACTS if name in written],
        config=dataclasses.asdict(config),
    )
    write_atomic(out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
    shared = distributed.from_main(json.dumps(summary).encode())  # a multi-process run: process 0's summary
    return summary if distributed.current().is_main else json.loads(shared)


def rescore_run(run_dir, copies: int | None = None) -> dict:
    """Re-score a finished run's best controller with the run's own plan: ``config.json`` and
    ``best_controller.json`` of ``run_dir``, the same fresh nudged copies (and model draws) as
    the run's closing re-score (:meth:`~snakejax.run.trainer.Trainer.rescore`), so the result
    equals ``summary.json``'s ``expected`` to the last bit.  ``copies`` replaces the plan's
    ``rescore`` count (then the copies are another set).  Returns the ``expected`` dict:
    ``nominal, copies, valid_copies, noise, model_ranges, mean, std, se``."""
    from ..control.files import load_controller

    run_dir = pathlib.Path(run_dir)
    if not run_dir.is_dir():
        raise NotADirectoryError(f"{run_dir}: not a run folder")
    best = run_dir / "best_controller.json"
    if not best.is_file():
        raise FileNotFoundError(f"{run_dir}: no best_controller.json (the run has not finished)")
    config = TrainConfig.from_json(run_dir / "config.json")
    n = config.rescore if copies is None else _scalar("copies", "int", copies)
    if n < 1:
        raise ValueError(f"copies must be a positive integer (the run's plan re-scores {config.rescore}), got {n}")
    if n != config.rescore:
        config = dataclasses.replace(config, rescore=n)
    saved = load_controller(best)
    return Trainer(config).rescore(np.asarray(saved.params, np.float64))
