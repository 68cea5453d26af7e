"""The fused CPU kernel: the engine's scored rollout, generated as C++ over SIMD lanes.

* :mod:`~snakejax.kernel.codegen` — jaxpr → straight-line C++ where every value is a vector
  of candidates (one rule per primitive; loops for scans, lane-group branches for conds), with
  its rules in :mod:`~snakejax.kernel.arrays` (elementwise, shapes, reductions) and
  :mod:`~snakejax.kernel.controlflow` (calls, ``cond``, ``scan``), and the C++ types, operator
  tables and literals in :mod:`~snakejax.kernel.cxx`.
* :mod:`~snakejax.kernel.build` — compile on first use, cache by a hash of source, compiler,
  flags and CPU; ``SNAKEJAX_KERNEL=0`` or no compiler → the pure-JAX engine.
* :mod:`~snakejax.kernel.rollout` — trace a function of one candidate, build it, call it
  through ``jax.ffi`` (or directly, for benchmarks).

``runtime.h`` (lane types, helpers) and ``driver.h`` (lane groups, threads, the FFI handler)
are hand-written and physics-free; the physics comes only from the traced engine.
:func:`snakejax.engine.evaluate.evaluate` and
:func:`snakejax.engine.gradients.kernel_objective` are the entry points.
"""
