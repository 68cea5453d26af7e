"""snakejax.physics."""
