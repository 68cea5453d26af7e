"""Search: problems and budgets, annealing, the library optimizers, smoothing, the ledger."""
