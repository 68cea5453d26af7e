"""Search: the ask/tell strategies (annealing, evosax evolution strategies) that ``snakejax train``
runs, and the optimizer study's problems, budgets, library optimizers, smoothing and ledger.

* :mod:`~snakejax.search.ask_tell` — the ask/tell interface, its config and state, the loop;
* :mod:`~snakejax.search.anneal` — restart and Metropolis annealing, and :data:`STRATEGIES`, every
  strategy by name;
* :mod:`~snakejax.search.evolution` — the evosax adapter, :class:`EvosaxStrategy`;
* :mod:`~snakejax.search.problem` — a loss over a box, its budget in simulated steps, results;
* :mod:`~snakejax.search.libraries` — optimistix, jaxopt and optax on a problem;
* :mod:`~snakejax.search.zeroth_order` — annealing and evolution strategies on a problem;
* :mod:`~snakejax.search.optimize` — every method by name (:data:`METHODS`) and :func:`minimise`;
* :mod:`~snakejax.search.smoothing` — Gaussian smoothing and its gradient estimators;
* :mod:`~snakejax.search.ledger` — the worm's objective for the study, with exact accounting.
"""
