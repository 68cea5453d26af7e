"""snakejax.search."""
