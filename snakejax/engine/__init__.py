"""The one place that runs a batch of candidates.

:mod:`~snakejax.engine.evaluate` scores a batch (:func:`~snakejax.engine.evaluate.evaluate`) or
records one rollout (:func:`~snakejax.engine.evaluate.evaluate_trajectory`);
:mod:`~snakejax.engine.fused` chooses the fused CPU kernel or the JAX engine
(:mod:`~snakejax.engine.xla`: fixed chunks of one compiled program, split over devices);
:mod:`~snakejax.engine.ground` builds the scored :class:`~snakejax.model.system.System`;
:mod:`~snakejax.engine.inputs` checks the inputs at the boundary;
:mod:`~snakejax.engine.gradients` differentiates the rollout on the same engines;
:mod:`~snakejax.engine.sharding` and :mod:`~snakejax.engine.distributed` split a batch over
devices and processes.
"""
