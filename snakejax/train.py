"""The main job: learn a gait (``snakejax train``), as one module: ``snakejax.train(config, out)``.

The run's stages live in :mod:`snakejax.run`: the plan :class:`TrainConfig`
(:mod:`~snakejax.run.plan`), the scorer :class:`Trainer` (:mod:`~snakejax.run.trainer`),
checkpoints, the run folder, progress, and :func:`train` / :func:`rescore_run`
(:mod:`~snakejax.run.loop`).  This module gathers them and, called, is :func:`train`.
"""

from __future__ import annotations

import sys
import types

from .run.checkpoint import CHECKPOINT_VERSION, HISTORY_FIELDS, load_checkpoint, save_checkpoint, write_history
from .run.folder import RunFolderBusy, check_run_folder, lock_run_folder, temporary_name, write_atomic
from .run.loop import ARTIFACTS, FIGURES, rescore_run, train
from .run.plan import AGGREGATES, FAMILIES, STRATEGIES, TrainConfig
from .run.trainer import Trainer

__all__ = [
    "AGGREGATES", "ARTIFACTS", "CHECKPOINT_VERSION", "FAMILIES", "FIGURES", "HISTORY_FIELDS", "STRATEGIES",
    "RunFolderBusy", "TrainConfig", "Trainer", "check_run_folder", "load_checkpoint", "lock_run_folder",
    "rescore_run", "save_checkpoint", "temporary_name", "train", "write_atomic", "write_history",
]


class _CallableModule(types.ModuleType):
    """``snakejax.train`` is this module and, called, its :func:`train` (``snakejax.train(config,
    out)``): the package exports ``train``, a name the submodule also binds."""

    def __call__(self, *args, **kwargs):
        return train(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
