"""Can gradients learn the gait faster than annealing, and where does chaos defeat them?

The study behind ``python experiments/gradient_vs_annealing.py`` (the command-line entry),
split by job:

* :mod:`gva.settings` — :class:`~gva.settings.Settings` (the protocol's numbers, the
  ``--quick`` preset) and the comparison objective;
* :mod:`gva.methods` — the method table: every compared method as a row of
  :data:`snakejax.search.optimize.METHODS` (run through :func:`snakejax.search.optimize.minimise`
  or that table) plus its study variant (loss scale, smoothing, estimator) and its
  hyperparameter grid;
* :mod:`gva.runner` — the ledger context, tuning and test runs, the stage controllers and
  the whole pipeline up to the summary (``results.json``'s content);
* :mod:`gva.diagnostics` — gradient size and spread against horizon / dt / stiffness, the
  finite-time Lyapunov exponent, estimator cosines, 1-D slices, transfer scores;
* :mod:`gva.report` — statistics (IQM, bootstrap), provenance (git commit, dirty tree,
  engine), tables (CSV, markdown), figures and ``verdict.md``.

Protocol
--------
* **One objective for every method**: the smooth gait (``GaitConfig(pause="pd",
  switching="smooth")``), one march/pause cycle (``--task short``: 0.5-s march + 0.3-s
  pause, 404 steps at dt = 2 ms; ``--task long``: 1.5 s + 0.5 s).  Every method maximises
  the smooth ``surrogate``; what is reported is the original's ``score`` (speed, 0 if the
  worm fell) of the best controller each run *evaluated* within its budget (the quantity
  annealing reports), and, beside it, the surrogate at the solution the library returned.
* **Equal budgets in simulated steps**: ``--budget`` rollouts' worth per run.  All
  rollouts go through one :class:`snakejax.search.ledger.Ledger` (compiled once, on the
  host; each chunk of candidates is one native batch of the engine), which records every
  evaluation; a value-and-gradient is charged at the gradient/forward cost ratio the script
  measures on its own compiled programs at start-up, and each run's record is cut at exactly
  the budget.  Learning curves are drawn from that record against charged steps and against
  wall-clock (see Outputs).
* **The same hyperparameter allowance per method**: ``--allowance`` configurations (3; 2
  with ``--quick``) from a fixed grid per method, each run on ``--tune-seeds`` separate
  seeds at ``--tune-fraction`` of the budget; the configuration with the best median is
  then run on the ``--seeds`` test seeds (0 … S−1; tuning seeds are 1000+).  Every method
  sees the same starting points (uniform in the box, one per seed); annealing and CMA-ES
  draw their own populations from the seed.
* **Statistics**: median and interquartile mean (IQM) over test seeds with percentile
  bootstrap 95% intervals (2000 resamples).

Methods: the original's restart annealing, Metropolis chains, optimistix BFGS / NonlinearCG
/ GradientDescent (sigmoid reparametrisation), jaxopt L-BFGS-B / ProjectedGradient (box),
optax Adam — each gradient optimizer on the raw and on the smoothed objective (sample
average of a fixed antithetic pair, σ = a fraction of each box side; Adam draws fresh noise
and uses either estimator) — evosax CMA-ES and OpenAI-ES when evosax is installed, and a
hybrid (restart annealing, then BFGS from its best).

Diagnostics at the start (seed 0's starting point), midway (restart annealing's best after
half the budget, seed 0) and final (best controller found) controllers: gradient norm and
relative spread of the per-sample gradients within σ_d of the controller versus horizon
(¼ … 3 controller periods of continuous marching), dt (1, 2, 4 ms) and contact stiffness
(×½, ×2); the finite-time Lyapunov exponent from the growth of the state's tangent; cosine
agreement of the first-order and zeroth-order estimates of ∇F_σ (and of each with itself on
split samples); 1-D slices of the objective along random directions at scales 1e-9 … 1e-1
(float64), on the comparison objective and on the original's 15-s objective.

Outputs (``--out``): ``results.csv`` (one row per method), ``results.md`` (the same table in
markdown), ``results.json`` (everything), ``learning_curves_steps.png``,
``learning_curves_wall.png``, ``gradient_variance_horizon.png``, ``chaos_slices.png``,
``estimator_cosine.png``, ``verdict.md`` and ``ledger.npz`` (every evaluation: run id, kind,
score, surrogate, controller, charged steps, wall time).  Every table records where it came
from: the git commit (``git rev-parse HEAD`` at run time), whether the working tree was
dirty, and the engine (snakejax's one batch-last engine).  The wall-clock curves are in
machine-seconds per run: a batch of S starts' elapsed time / S (jaxopt-lbfgsb runs its
starts one after another, its own elapsed time); the rollouts' compilation is excluded, each
optimizer's own small program's is included.

``--quick`` runs the whole pipeline in minutes (2 seeds, 1 tuning seed, allowance 2, tiny
budgets, short diagnostics) and writes every file; its numbers mean little.

Imports: the package lives in ``experiments/`` and is imported as ``gva`` with that folder on
``sys.path`` (as every experiment script imports ``common``); its modules import each other
relatively.
"""

from __future__ import annotations

import pathlib

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[1]
"""The ``experiments/`` folder (on ``sys.path`` whenever ``gva`` is importable)."""

ROOT = EXPERIMENTS.parent
"""Repository root."""

SCRIPT = "experiments/gradient_vs_annealing.py"
"""The command-line entry, as written in ``results.json``'s ``command``."""
