"""A worm objective compiled once, evaluated on the host, with a ledger of every evaluation.

Comparing a dozen optimizers fairly needs (i) the same objective for all, (ii) exact
accounting of what each spent, and (iii) no per-optimizer recompilation of the rollout
(each compile of a rollout program takes tens of seconds on a CPU).  :class:`Ledger`
compiles two batched programs once — the rollout's value and its value-and-gradient (in
:mod:`snakejax.engine.gradients`' mode) on fixed-size chunks — and exposes the objective to the
optimizer libraries as a JAX function, :meth:`Ledger.problem`'s loss, that calls them
through ``jax.pure_callback`` (batched over ``vmap`` with ``vmap_method="broadcast_all"``)
and has a ``jax.custom_vjp`` whose forward rule fetches value and gradient together.  Every
library (optimistix's ``linearize``, jaxopt's and optax's ``value_and_grad``, evosax's plain
calls) therefore runs its own logic in JAX while each rollout is counted exactly once.

Every evaluated row is recorded (:meth:`Ledger.table`): the run id it was charged to, the
kind (value or value-and-gradient), its score and surrogate, and the wall time.  Costs in
simulated steps follow the :class:`~snakejax.search.optimize.CostModel` (a gradient row costs
``gradient_factor`` × ``n_steps``).  :meth:`Ledger.curves` turns the records into
best-score-so-far curves against charged steps and wall time, truncated at a budget, so
that every method is compared at exactly the same budget even where a library overruns it
(e.g. the last line search).

Caveats: JAX may in principle re-run or drop a ``pure_callback`` (it assumes purity); in
these programs it is called once per evaluation (the tests check the counts).  Inside
vmapped loops (line searches, ``while_loop``) starts that have finished still ride along
in the batch; those rows are recorded (and charged) like any other, which is the real
cost of batched multi-start.  Non-finite gradients (a blown-up rollout) are returned as 0.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from ..control.controller import ControllerLayout
from ..engine import gradients
from ..physics import algebra as al
from ..task.objective import ObjectiveConfig, rollout
from .problem import CostModel, Problem

KIND_VALUE = 0
KIND_GRADIENT = 1


class Ledger:
    """Host-side, compiled-once evaluator of one worm objective, recording every evaluation.

    Args:
        system: the model (its dtype is the evaluation dtype).
        dt: step (s); n_steps: steps per rollout (static).
        layout, config: controller layout and objective settings.
        chunk: rows per compiled call (a call of M rows runs ceil(M/chunk) chunks, the last
            padded; padding is not charged).
        mode: gradient mode (:data:`snakejax.engine.gradients.MODES`).
        checkpoint_every: reverse mode's block length (``"auto"``: √n).
        gradient_factor: charge of a value-and-gradient in forward passes (default: the
            measured :data:`snakejax.engine.gradients.REVERSE_COST` / ``FORWARD_COST``; see
            :meth:`measure_gradient_factor`).
        engine: ``"auto"`` (default: the fused kernel, :func:`snakejax.engine.gradients.system_kernels`,
            where it runs this system in reverse mode, else the JAX engine), ``"kernel"`` or
            ``"jax"``.  The kernel evaluates every row of a call at once (no chunks);
            :attr:`engine` says which one runs.
    """

    def __init__(
        self,
        system,
        dt: float,
        n_steps: int,
        layout: ControllerLayout | None = None,
        config: ObjectiveConfig | None = None,
        *,
        chunk: int = 8,
        mode: str | None = None,
        checkpoint_every="auto",
        gradient_factor: float | None = None,
        engine: str = "auto",
    ):
        if not isinstance(chunk, int) or chunk < 1:
            raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
        if not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
            raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
        self.system = system
        self.dt = float(dt)
        self.n_steps = int(n_steps)
        self.layout = ControllerLayout(n_muscles=system.spec.n_muscles) if layout is None else layout
        self.config = ObjectiveConfig() if config is None else config
        self.chunk = chunk
        self.mode = gradients.DEFAULT_MODE if mode is None else mode
        if self.mode not in gradients.MODES:
            raise ValueError(f"mode must be one of {gradients.MODES}, got {self.mode!r}")
        self.gradient_factor = gradients.mode_cost(self.mode) if gradient_factor is None else float(gradient_factor)
        self.dtype = system.dtype
        self._np_dtype = np.dtype(jnp.dtype(system.dtype).name)
        lay, cfg, n = self.layout, self.config, self.n_steps

        def value(th):
            out = rollout(system, th, dt, n, lay, cfg)
            return out.surrogate, out.score

        def grad(th):
            out, g = gradients.rollout_value_and_grad(system, th, dt, n, lay, cfg, mode=self.mode,
                                                      checkpoint_every=checkpoint_every)
            return out.surrogate, out.score, jnp.where(jnp.isfinite(g), g, 0.0)

        kernels = gradients.system_kernels(system, dt, n, lay, cfg, engine=engine) if self.mode == "reverse" else None
        if kernels is None and engine == "kernel":
            raise ValueError("engine='kernel' needs mode='reverse' (the gradient kernel is reverse mode)")
        self.engine = "jax" if kernels is None else "kernel"
        if kernels is not None:
            def k_value(th):
                out = kernels.value(th)
                return out.surrogate, out.score

            def k_grad(th):
                out, g = kernels.value_and_grad(th)
                return out.surrogate, out.score, np.where(np.isfinite(g), g, 0.0)

            self._value, self._grad = k_value, k_grad
        else:
            # A chunk of candidates is one batch of the engine (elementwise lanes); compiled
            # with fast math where every lane runs the vector body.
            fm = al.fast_math_safe(chunk)
            self._value = al.jit(value, fast_math=fm)
            self._grad = al.jit(grad, fast_math=fm)
        self._rows: list[tuple] = []
        self._t0 = time.perf_counter()
        self.compile_seconds = 0.0

    # -- compilation and cost ---------------------------------------------------------------
    def warm_up(self) -> float:
        """Compile both programs (seconds spent); not recorded in the ledger."""
        t0 = time.perf_counter()
        x = np.tile(np.mean(self.layout.bounds(), axis=0), (self.chunk, 1)).astype(self._np_dtype)
        with jax.default_device(None):
            jax.block_until_ready(self._value(x))
            jax.block_until_ready(self._grad(x))
        self.compile_seconds = time.perf_counter() - t0
        return self.compile_seconds

    def measure_gradient_factor(self, key=None, repeats: int = 3) -> float:
        """Time one chunk of value-and-gradients against one chunk of values (median of
        ``repeats``) on random controllers, set :attr:`gradient_factor` to the ratio and
        return it.  Not recorded in the ledger."""
        key = jax.random.PRNGKey(0) if key is None else key
        x = np.asarray(self.layout.sample(key, (self.chunk,), dtype=self.dtype))
        jax.block_until_ready(self._value(x))
        jax.block_until_ready(self._grad(x))
        tv, tg = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(self._value(x))
            tv.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            jax.block_until_ready(self._grad(x))
            tg.append(time.perf_counter() - t0)
        self.gradient_factor = float(np.median(tg) / np.median(tv))
        self.value_seconds = float(np.median(tv))
        self.gradient_seconds = float(np.median(tg))
        return self.gradient_factor

    @property
    def cost(self) -> CostModel:
        return CostModel(value_steps=float(self.n_steps), gradient_factor=self.gradient_factor)

    # -- host evaluation ----------------------------------------------------------------------
    def _run(self, fn, x):
        # Every call runs whole chunks (the last padded with copies of the last row): one
        # compiled program per kind, and the engine is elementwise, so padding never changes
        # a row's bits.
        m = x.shape[0]
        if self.engine == "kernel":  # all rows in one call; lanes are independent bit for bit
            return [np.asarray(p) for p in fn(np.ascontiguousarray(x))]
        pad = (-m) % self.chunk
        xs = np.concatenate([x, np.repeat(x[-1:], pad, 0)]) if pad else x
        sizes = [self.chunk] * (xs.shape[0] // self.chunk)
        parts, i = [], 0
        # Inside a pure_callback JAX sets a default device; without resetting it every
        # compiled function would be looked up under a different cache key and recompiled.
        with jax.default_device(None):
            for size in sizes:
                parts.append(jax.device_get(fn(np.ascontiguousarray(xs[i : i + size]))))
                i += size
        return [np.concatenate([np.asarray(p[j]) for p in parts])[:m] for j in range(len(parts[0]))]

    def _record(self, kind, rid, surrogate, score, x, t_start):
        t = time.perf_counter() - self._t0
        self._rows.append((np.asarray(rid, np.int64).ravel(), kind, np.asarray(surrogate, np.float64),
                           np.asarray(score, np.float64), t, np.array(x), t_start))

    def evaluate(self, thetas, run_id=-1, gradient: bool = False):
        """Evaluate (B, P) controllers on the host and record them under ``run_id``.

        Returns ``(surrogate, score)`` or, with ``gradient``, ``(surrogate, score, grad)``
        as numpy arrays (grad of the surrogate, (B, P)).
        """
        x = np.asarray(thetas, dtype=self._np_dtype)
        if x.ndim != 2 or x.shape[1] != self.layout.n_params:
            raise ValueError(f"thetas must have shape (B, {self.layout.n_params}), got {x.shape}")
        rid = np.broadcast_to(np.asarray(run_id), (x.shape[0],))
        t_start = self.now()
        out = self._run(self._grad if gradient else self._value, x)
        self._record(KIND_GRADIENT if gradient else KIND_VALUE, rid, out[0], out[1], x, t_start)
        return tuple(out)

    def _host_value(self, x, rid):
        x = np.asarray(x)
        shape = x.shape[:-1]
        s, _ = self.evaluate(x.reshape(-1, x.shape[-1]), np.asarray(rid).reshape(-1))
        return (-s).reshape(shape).astype(x.dtype)

    def _host_grad(self, x, rid):
        x = np.asarray(x)
        shape = x.shape[:-1]
        s, _, g = self.evaluate(x.reshape(-1, x.shape[-1]), np.asarray(rid).reshape(-1), gradient=True)
        return (-s).reshape(shape).astype(x.dtype), (-g).reshape(x.shape).astype(x.dtype)

    def loss_fn(self):
        """The JAX loss ``(θ (P,), run_id ()) -> −surrogate``: host-evaluated and recorded,
        differentiable (reverse or forward over it gives the ledger's gradient)."""
        ledger = self

        @jax.custom_vjp
        def loss(x, rid):
            return jax.pure_callback(ledger._host_value, jax.ShapeDtypeStruct(x.shape[:-1], x.dtype), x, rid,
                                     vmap_method="broadcast_all")

        def fwd(x, rid):
            v, g = jax.pure_callback(
                ledger._host_grad,
                (jax.ShapeDtypeStruct(x.shape[:-1], x.dtype), jax.ShapeDtypeStruct(x.shape, x.dtype)),
                x,
                rid,
                vmap_method="broadcast_all",
            )
            return v, g

        def bwd(g, ct):
            return ct * g, None

        loss.defvjp(fwd, bwd)
        return loss

    def problem(self, dtype=None) -> Problem:
        """The :class:`~snakejax.search.optimize.Problem` (loss = −surrogate, args = the run id (),
        int32) over the controller box, charged by :attr:`cost`.  Forward-mode libraries
        (optimistix's ``autodiff_mode="fwd"``) are not supported through the callback:
        the problem's mode is ``"reverse"`` whatever the ledger computes inside."""
        lo, hi = self.layout.bounds()
        f = self.dtype if dtype is None else dtype
        return Problem(loss=self.loss_fn(), lower=jnp.asarray(lo, f), upper=jnp.asarray(hi, f), cost=self.cost,
                       mode="reverse")

    # -- the records ----------------------------------------------------------------------------
    def now(self) -> float:
        """The ledger's clock (s since it was made), the time base of :meth:`table`."""
        return time.perf_counter() - self._t0

    def mark(self) -> int:
        """Index of the next record (to slice one method's records out later)."""
        return len(self._rows)

    def table(self, start: int = 0, stop: int | None = None) -> dict[str, np.ndarray]:
        """Records ``start:stop`` as flat columns: ``run``, ``kind``, ``surrogate``, ``score``,
        ``time`` and ``start`` (s since the ledger was made, at the end and the start of the
        host call), ``steps`` (charged), ``call`` (index of the host call) and ``theta``
        (rows, P)."""
        rows = self._rows[start:stop]
        if not rows:
            z = np.zeros(0)
            return dict(run=z.astype(int), kind=z.astype(int), surrogate=z, score=z, time=z, start=z, steps=z,
                        call=z.astype(int), theta=np.zeros((0, self.layout.n_params)))
        run = np.concatenate([r[0] for r in rows])
        kind = np.concatenate([np.full(len(r[0]), r[1]) for r in rows])
        call = np.concatenate([np.full(len(r[0]), start + i) for i, r in enumerate(rows)])
        t = np.concatenate([np.full(len(r[0]), r[4]) for r in rows])
        t_start = np.concatenate([np.full(len(r[0]), r[6]) for r in rows])
        steps = np.where(kind == KIND_GRADIENT, self.gradient_factor * self.n_steps, float(self.n_steps))
        return dict(run=run, kind=kind, surrogate=np.concatenate([r[2] for r in rows]),
                    score=np.concatenate([r[3] for r in rows]), time=t, start=t_start, steps=steps, call=call,
                    theta=np.concatenate([r[5] for r in rows]))

    def save(self, path, start: int = 0, stop: int | None = None):
        """Write records ``start:stop`` (:meth:`table`) to a compressed ``.npz`` file, with the
        cost model, for re-analysis."""
        tab = self.table(start, stop)
        np.savez_compressed(path, n_steps=self.n_steps, gradient_factor=self.gradient_factor, **tab)

    def charged(self, run_ids, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Simulated steps charged to each of ``run_ids`` in records ``start:stop``."""
        tab = self.table(start, stop)
        return np.array([tab["steps"][tab["run"] == r].sum() for r in np.atleast_1d(run_ids)])

    def curves(self, run_ids, budget: float, grid: np.ndarray, start: int = 0, stop: int | None = None,
               time_grid: np.ndarray | None = None, time_scale: float = 1.0):
        """Best score so far for each run, against charged steps (and wall time).

        Each run's records are taken in order and cut where the charged steps pass
        ``budget``.  Returns a dict with ``best`` (R,), the best score within budget, and
        ``best_theta`` (R, P) where it was found; ``best_surrogate`` (R,); ``used`` (R,)
        the steps charged within budget; ``steps`` (R, len(grid)), the best score after
        ``grid`` steps (NaN before the first record); and, with ``time_grid``, ``time``
        (R, len(time_grid)) against wall-clock: seconds since the start of the run's first
        host call, times ``time_scale`` (e.g. 1/S for S starts sharing the machine in one
        batch, so that the axis is machine-seconds per run).
        """
        tab = self.table(start, stop)
        R = len(np.atleast_1d(run_ids))
        best = np.full(R, np.nan)
        best_theta = np.full((R, self.layout.n_params), np.nan)
        best_sur = np.full(R, np.nan)
        by_steps = np.full((R, len(grid)), np.nan)
        by_time = None if time_grid is None else np.full((R, len(time_grid)), np.nan)
        used = np.zeros(R)
        for i, r in enumerate(np.atleast_1d(run_ids)):
            m = tab["run"] == r
            if not m.any():
                continue
            cum = np.cumsum(tab["steps"][m])
            keep = cum <= budget * (1 + 1e-9)
            if not keep.any():
                continue
            sc = np.where(np.isfinite(tab["score"][m]), tab["score"][m], -np.inf)[keep]
            su = np.where(np.isfinite(tab["surrogate"][m]), tab["surrogate"][m], -np.inf)[keep]
            run_best = np.maximum.accumulate(sc)
            best[i] = run_best[-1]
            best_theta[i] = tab["theta"][m][keep][int(np.argmax(sc))]
            best_sur[i] = su.max()
            used[i] = cum[keep][-1]
            idx = np.searchsorted(cum[keep], grid, side="right") - 1
            by_steps[i] = np.where(idx >= 0, run_best[np.maximum(idx, 0)], np.nan)
            if time_grid is not None:
                tt = (tab["time"][m][keep] - tab["start"][m][0]) * time_scale
                j = np.searchsorted(tt, time_grid, side="right") - 1
                by_time[i] = np.where(j >= 0, run_best[np.maximum(j, 0)], np.nan)
        out = dict(best=best, best_theta=best_theta, best_surrogate=best_sur, steps=by_steps, used=used,
                   seconds=np.array([(tab["time"][tab["run"] == r].max() - tab["start"][tab["run"] == r].min()) * time_scale
                                     if np.any(tab["run"] == r) else np.nan for r in np.atleast_1d(run_ids)]))
        if by_time is not None:
            out["time"] = by_time
        return out
