"""The model: the static :class:`~.spec.WormSpec`, the traced :class:`~.system.System`, the
terrain, model variations, the batch-last :class:`~.state.State`, and the MJCF export."""
