"""The task: the original's objective, batched evaluation, sharding, gradients, chaos."""
