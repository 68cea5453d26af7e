"""Checkpoints and the history table of a run folder.

``checkpoint.npz`` holds the strategy's state and the history after the last finished
iteration, fingerprinted by the plan's digest (a checkpoint of another plan is refused);
``history.csv`` one row per iteration.  Both are written atomically
(:func:`~snakejax.run.folder.write_atomic`).
"""

from __future__ import annotations

import csv
import io
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from ..search import anneal
from .folder import write_atomic
from .plan import TrainConfig

CHECKPOINT_VERSION = 1
HISTORY_FIELDS = (
    "iteration",
    "best_speed",
    "best_se",
    "population_mean",
    "population_std",
    "valid_fraction",
    "r",
    "temperature",
    "evaluations",
    "sim_steps",
    "wall_time",
)


_STATE_FIELDS = tuple(k for k in anneal.AnnealState.__dataclass_fields__ if k != "extra")
_LATER_HISTORY = ("best_se",)


def save_checkpoint(path: pathlib.Path, config: TrainConfig, state: anneal.AnnealState, history: list[dict]):
    arrays = {f"state_{k}": np.asarray(getattr(state, k)) for k in _STATE_FIELDS}
    for i, leaf in enumerate(jax.tree_util.tree_leaves(state.extra)):  # a strategy's own state
        arrays[f"state_extra_{i}"] = np.asarray(leaf)
    for k in HISTORY_FIELDS:
        arrays[f"history_{k}"] = np.asarray([row[k] for row in history], dtype=np.float64)
    arrays["version"] = np.asarray(CHECKPOINT_VERSION)
    arrays["digest"] = np.asarray(config.digest())
    write_atomic(path, lambda fh: np.savez(fh, **arrays))


def load_checkpoint(path: pathlib.Path, config: TrainConfig, template: anneal.AnnealState):
    """Read a checkpoint back, checking it belongs to ``config`` and has the right shapes."""
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise
    except Exception as e:  # zipfile / format errors
        raise ValueError(f"{path}: corrupt checkpoint ({type(e).__name__}: {e})") from None
    if int(data.get("version", -1)) != CHECKPOINT_VERSION:
        raise ValueError(f"{path}: unsupported checkpoint version {data.get('version')}")
    if str(data.get("digest")) not in config.digests():
        raise ValueError(f"{path}: checkpoint does not match this run's config.json (different settings)")
    fields = {}
    for k in _STATE_FIELDS:
        ref = getattr(template, k)
        arr = data.get(f"state_{k}")
        if arr is None or arr.shape != ref.shape:
            raise ValueError(f"{path}: checkpoint field {k} missing or of wrong shape")
        fields[k] = jnp.asarray(arr, ref.dtype)
    refs, treedef = jax.tree_util.tree_flatten(template.extra)
    leaves = []
    for i, ref in enumerate(refs):
        arr = data.get(f"state_extra_{i}")
        if arr is None or arr.shape != np.shape(ref):
            raise ValueError(f"{path}: checkpoint strategy state {i} missing or of wrong shape")
        leaves.append(jnp.asarray(arr, jnp.asarray(ref).dtype))
    state = anneal.AnnealState(**fields, extra=jax.tree_util.tree_unflatten(treedef, leaves))
    n = int(state.iteration)
    history = []
    for i in range(n):
        row = {}
        for k in HISTORY_FIELDS:
            col = data.get(f"history_{k}")
            if col is None and k in _LATER_HISTORY:  # a checkpoint written before the column
                col = np.full(n, np.nan)
            if col is None or col.shape != (n,):
                raise ValueError(f"{path}: checkpoint history column {k} missing or inconsistent")
            v = float(col[i])
            row[k] = int(v) if k in ("iteration", "evaluations", "sim_steps") else v
        history.append(row)
    return state, history


def write_history(path: pathlib.Path, history: list[dict]):
    text = io.StringIO(newline="")
    w = csv.DictWriter(text, fieldnames=HISTORY_FIELDS)
    w.writeheader()
    w.writerows(history)
    write_atomic(path, text.getvalue().encode())
