"""A training run, stage by stage: the plan (:class:`~snakejax.run.plan.TrainConfig`), the
scorer and one iteration (:class:`~snakejax.run.trainer.Trainer`), checkpoints and history, the
locked run folder, progress, and the loop that ties them (:func:`~snakejax.run.loop.train`,
:func:`~snakejax.run.loop.rescore_run`)."""
