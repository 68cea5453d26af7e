"""snakejax.model."""
