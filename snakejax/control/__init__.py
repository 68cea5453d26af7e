"""snakejax.control."""
