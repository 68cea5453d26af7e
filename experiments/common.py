"""Helpers shared by the experiment scripts (``slopes.py``, ``sensitivity.py``, ``sweep.py``).

One job: the plumbing every study needs and none should re-invent —

* :func:`setup_jax` — the opt-in persistent compilation cache (``SNAKEJAX_JAX_CACHE``, the
  same variable the test suite uses) and float64 when asked;
* :func:`objective_config` — the objective of a study: the original's (3 march/pause
  cycles of 3 s + at most 2 s) or the short ``--quick`` one (1 cycle of 0.5 s + 0.3 s);
* :func:`controllers_from_args` — ``LABEL=PATH`` / preset arguments → labelled
  :class:`~snakejax.SavedController` list, defaulting to lee2009 plus whatever trained
  controllers exist under ``runs/``;
* :func:`write_csv` / :func:`append_csv` / :func:`read_csv` — tidy tables.

The scripts are run from the repository root (``python experiments/NAME.py``); notebooks put
``experiments/`` on ``sys.path`` and import them.
"""

from __future__ import annotations

import csv
import io
import math
import os
import pathlib
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
"""Repository root (controller defaults below are relative to it)."""

FLAT_BEST = ROOT / "runs" / "default" / "best_controller.json"
"""Where ``snakejax train --out runs/default`` leaves the flat-trained best controller."""

SLOPE_BEST = ROOT / "runs" / "slope-robust" / "best_controller.json"
"""Where ``experiments/slopes.py --train-robust`` leaves the slope-trained best controller."""

SHIPPED_SLOPE = ROOT / "docs" / "controllers" / "slope02_wave_min_seed1.json"
"""The shipped slope gait (CMA-ES travelling wave trained on slope 0.2 on three models at once;
it passes the solidity audit and, unlike the solid-body files, runs at the studies' dt = 2 ms)."""

PERMEABLE_GAITS = ROOT / "docs" / "data" / "permeable_gaits"
"""Gaits found on the permeable body that fail the solidity audit (their segments pass through
each other): kept as data for the studies that measured them, not shipped."""

QUICK_TIMING = dict(march_time=0.5, max_pause=0.3, n_cycles=1)
"""The ``--quick`` objective: one cycle of a 0.5-s march and at most 0.3 s of pause (≈ 400
steps at dt = 2 ms instead of ≈ 7500): for smoke tests only, the numbers mean little."""

FULL_TIMING = dict(march_time=3.0, max_pause=2.0, n_cycles=3)
"""The original's objective: 3 cycles of a 3-s march and at most 2 s of pause (15 s)."""


def setup_jax(x64: bool = False, agg: bool = True):
    """Configure JAX before any computation: persistent compile cache if ``SNAKEJAX_JAX_CACHE``
    names a folder, and 64-bit floats if ``x64`` (needed for any float64 evaluation).  With
    ``agg`` (scripts; notebooks pass False) matplotlib draws off-screen."""
    import jax

    if agg:
        import matplotlib

        matplotlib.use("Agg")

    cache = os.environ.get("SNAKEJAX_JAX_CACHE")
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    if x64:
        jax.config.update("jax_enable_x64", True)
    return jax


def time_kernel(kern, lane_args, shared_args, n_steps: int, threads: int, repeats: int = 3):
    """Call a built kernel directly (:meth:`snakejax.kernel.rollout.Kernel.numpy`, no XLA
    dispatch) once to warm up, then ``repeats`` times.  Returns ``(outputs, wall s, CPU s)``
    of the fastest call (CPU: ``time.process_time``, all threads)."""
    import time

    out = kern.numpy(lane_args, shared_args, n_steps, threads=threads)
    best = (math.inf, math.inf)
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        kern.numpy(lane_args, shared_args, n_steps, threads=threads)
        best = min(best, (time.perf_counter() - w0, time.process_time() - c0), key=lambda x: x[0])
    return (out, *best)


def kernel_throughput(spec, layout, thetas, terrain, n_steps: int, dt: float, threads: int) -> dict:
    """Build (or load) the float32 fused kernel of the default objective for ``spec`` and ``layout`` on
    ``terrain`` and time it on ``thetas`` (B, P) (:func:`time_kernel`; every lane its own field of a
    seeded terrain): rates per wall and per CPU second, build seconds, the kernel's size, the ISA."""
    import jax.numpy as jnp
    import numpy as np

    import snakejax as sj
    from snakejax.engine import fused
    from snakejax.kernel import build

    f = jnp.dtype("float32")
    t0 = time.perf_counter()
    avals, leaves = fused.ground_avals_of(terrain, sj.ContactParams(), f)
    kern = fused.kernel_evaluator(spec, layout, sj.ObjectiveConfig(), f.name, avals)
    build_s = time.perf_counter() - t0
    B = thetas.shape[0]
    args = fused.kernel_lanes(thetas, np.float32, seeds=fused.lane_seeds(terrain, B))
    shared = [np.asarray(x) for x in leaves] + [np.asarray(dt, np.float32)]
    _, wall, cpu = time_kernel(kern, args, shared, n_steps, threads)
    return dict(engine="kernel", threads=threads, batch=B, n_steps=n_steps, seconds=wall, cpu_seconds=cpu,
                candidate_steps_per_s=B * n_steps / wall, candidate_steps_per_cpu_s=B * n_steps / cpu,
                build_s=build_s, build_compile_s=kern.build_seconds,
                library_bytes=pathlib.Path(kern.library).stat().st_size, source_bytes=len(kern.source),
                isa=build.vector_isa())


def cost_workloads(gait: str, label: str, batch: int, quick: bool) -> dict:
    """The cost benchmarks' workloads, ``{name: (spec, layout, thetas (batch, P))}``: ``random``
    (random controllers of the original's 3-muscle layout on the default worm; left out when
    ``quick``) and ``label`` (``batch`` nudged copies of the controller ``gait`` on its own body)."""
    import jax
    import numpy as np

    import snakejax as sj

    saved = sj.resolve_controller(gait)
    base = sj.ControllerLayout()
    out = {} if quick else {
        "random": (sj.WormSpec(), base, np.asarray(base.sample(jax.random.PRNGKey(0), (batch,)), np.float64))}
    out[label] = (saved.spec, saved.layout, nudged(saved.params, saved.layout, 1e-4, batch))
    return out


def objective_config(quick: bool = False, march_time=None, max_pause=None, n_cycles=None, **gait):
    """The study's :class:`~snakejax.ObjectiveConfig` (quick or the original's timing; explicit
    arguments override).  Extra keywords go to :class:`~snakejax.GaitConfig` (e.g. ``pause="pd"``).

    Built exactly like :meth:`snakejax.train.TrainConfig.objective` for the same timing, so
    training and evaluation share one compiled evaluator.
    """
    from snakejax import GaitConfig, ObjectiveConfig

    t = dict(QUICK_TIMING if quick else FULL_TIMING)
    for k, v in (("march_time", march_time), ("max_pause", max_pause), ("n_cycles", n_cycles)):
        if v is not None:
            t[k] = v
    return ObjectiveConfig(
        gait=GaitConfig(march_time=t["march_time"], max_pause=t["max_pause"], **gait), n_cycles=int(t["n_cycles"])
    )


def parse_floats(text: str, flag: str) -> list[float]:
    """``"a,b,c"`` or a range ``"start:stop:step"`` (stop included) → list of floats."""
    from snakejax.cli.options import comma_list

    text = text.strip()
    if ":" not in text:
        try:
            return comma_list(text, flag)
        except ValueError as e:
            raise SystemExit(str(e)) from None
    try:
        a, b, s = (float(x) for x in text.split(":"))
        if not s > 0:
            raise ValueError
    except ValueError:
        raise SystemExit(f"{flag}: expected comma-separated numbers or start:stop:step, got {text!r}") from None
    n = int(math.floor((b - a) / s + 1e-9)) + 1
    return [round(a + i * s, 12) for i in range(n)]


def parse_ints(text: str, flag: str) -> list[int]:
    """``"a,b,c"`` → list of positive integers."""
    from snakejax.cli.options import comma_list

    try:
        vals = comma_list(text, flag, int)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    if min(vals) < 1:
        raise SystemExit(f"{flag}: expected positive integers, got {text!r}")
    return vals


def default_controller_args() -> list[str]:
    """lee2009, plus ``flat=runs/default/best_controller.json``,
    ``slope=runs/slope-robust/best_controller.json`` and the shipped
    ``shipped-slope=docs/controllers/slope02_wave_min_seed1.json`` where those files exist."""
    args = ["lee2009"]
    for label, path in (("flat", FLAT_BEST), ("slope", SLOPE_BEST), ("shipped-slope", SHIPPED_SLOPE)):
        if path.is_file():
            args.append(f"{label}={path}")
    return args


def controllers_from_args(items):
    """``["lee2009", "flat=runs/default/best_controller.json", "my.json"]`` → list of
    ``(label, SavedController)``.  A label defaults to the preset name or the file's ``name``.

    Raises:
        SystemExit: an unknown preset, a missing or invalid file, or a repeated label.
    """
    from snakejax import resolve_controller

    out, seen = [], set()
    for item in items:
        label, _, target = item.partition("=") if "=" in item else ("", "", item)
        try:
            saved = resolve_controller(target)
        except (FileNotFoundError, ValueError) as e:
            raise SystemExit(f"controller {item!r}: {e}") from None
        label = label or saved.name or pathlib.Path(target).stem
        if label in seen:
            raise SystemExit(f"controller label {label!r} used twice; name them LABEL=PATH")
        seen.add(label)
        out.append((label, saved))
    return out


def nudged(theta, layout, scale: float, n: int, seed: int = 0):
    """``n`` copies of ``theta`` (P,): copy 0 unchanged, the others moved by
    ``scale·(upper − lower)·N(0, 1)`` per entry (weights and period), clipped to the box.

    Returns:
        (n, P) float64.
    """
    import numpy as np

    lo, hi = layout.bounds()
    rng = np.random.default_rng(seed)
    th = np.repeat(np.asarray(theta, np.float64)[None], n, 0)
    if n > 1 and scale > 0:
        th[1:] = np.clip(th[1:] + scale * (hi - lo) * rng.standard_normal((n - 1, len(lo))), lo, hi)
    return th


def _cell(v):
    import numpy as np

    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return repr(float(v)) if math.isfinite(v) else ""
    return v


def write_csv(rows: list[dict], path, columns) -> pathlib.Path:
    """Write ``rows`` (dicts) with exactly ``columns``; NaN/inf become empty cells, bools 0/1."""
    path = pathlib.Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _cell(r.get(k, "")) for k in columns})
    os.replace(tmp, path)
    return path


def append_csv(rows: list[dict], path, columns) -> None:
    """Append ``rows`` to ``path`` (writing the header first if the file is new), flushed and
    fsynced so that a killed run keeps every row it reported."""
    path = pathlib.Path(path)
    new = not path.exists() or path.stat().st_size == 0
    with open(path, "a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        if new:
            w.writeheader()
        for r in rows:
            w.writerow({k: _cell(r.get(k, "")) for k in columns})
        fh.flush()
        os.fsync(fh.fileno())


def read_csv(path) -> list[dict]:
    """Rows of a CSV as dicts of strings ([] if the file does not exist).  A last line cut
    short by a kill (no final newline, or fewer fields than the header) is dropped."""
    path = pathlib.Path(path)
    if not path.exists():
        return []
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    r = csv.DictReader(io.StringIO(text, newline=""))
    return [row for row in r if None not in row.values() and None not in row]


def repair_csv(path, columns, keep=None) -> int:
    """Rewrite ``path`` with only its complete rows (see :func:`read_csv`), and of those only
    the ones ``keep(row)`` accepts; returns how many rows were dropped.  Untouched if clean."""
    path = pathlib.Path(path)
    if not path.exists():
        return 0
    rows = read_csv(path)
    good = [r for r in rows if keep is None or keep(r)]
    n_lines = sum(1 for line in path.read_text().splitlines() if line.strip()) - 1
    if len(good) != n_lines:
        write_csv(good, path, columns)
    return n_lines - len(good)


def num(x) -> float:
    """A CSV cell → float (empty → NaN)."""
    return float(x) if x not in ("", None) else math.nan
