"""snakejax.viz."""
