"""snakejax.task."""
