"""The scored rollout as a fused CPU kernel, generated from the JAX definition.

:func:`kernel_evaluator` traces the very function the JAX evaluator runs
(:func:`snakejax.task.objective.rollout` of one candidate on ``ground_system``: tent
controller, march/pause switching, the objective monitor, blow-up freeze, the clock) to a
jaxpr, lowers it with :mod:`snakejax.kernel.codegen` to C++ over SIMD lanes, builds it
(:mod:`snakejax.kernel.build`) and calls it from ``jax.jit`` through ``jax.ffi``.  The
physics is never written twice: change the engine and the kernel follows on the next call.

The trace runs with :data:`snakejax.physics.algebra.BARRIERS` off: the barriers are hints
for XLA's fusion and never change a value.  The step count is a runtime argument (the
sentinel :data:`~snakejax.kernel.codegen.RUNTIME_LENGTH`), so one build serves every
horizon.  The worm spec, layout, objective config, dtype and the terrain's structure are
static: each is traced and lowered again, but the numbers they put into the program (masses,
stiffness, march time, heading…) are read from constant tables passed at run time, so
configurations that differ only in such numbers have the same C++ source and share one
compiled library.

Reverse mode: the returned function is a ``jax.custom_vjp`` whose backward pass is the
pure-JAX engine's (the same jaxpr, differentiated by JAX), so ``jax.grad`` through a
kernel evaluation gives the JAX engine's gradient.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from ..physics import algebra as al
from . import build, codegen


@contextlib.contextmanager
def _kernel_trace():
    """Trace as the kernel wants: no XLA fusion barriers, contact under per-point branches."""
    old = al.BARRIERS, al.POINT_BRANCHES
    al.BARRIERS, al.POINT_BRANCHES = False, True
    try:
        yield
    finally:
        al.BARRIERS, al.POINT_BRANCHES = old


def default_threads() -> int:
    """Threads a kernel call uses: ``$SNAKEJAX_THREADS``, else the CPUs this process may use."""
    env = os.environ.get("SNAKEJAX_THREADS")
    if env:
        n = int(env)
        if n < 1:
            raise ValueError(f"SNAKEJAX_THREADS must be a positive integer, got {env!r}")
        return n
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


@dataclasses.dataclass(frozen=True)
class Kernel:
    """A built kernel: ``lanes`` candidates per vector, its FFI target, ports and source."""

    target: str
    library: str
    lanes: int
    inputs: tuple
    outputs: tuple
    out_tree: object
    source: str
    build_seconds: float
    tapes: tuple = ()  # per-thread buffers: (dtype, rows "n_steps" or a number, row size in lane vectors)
    float_dtype: str = "float32"
    constants: tuple = ()  # the lifted constant tables (np arrays), the last shared inputs (codegen.Lowering.const)

    def tape_bytes(self, n_steps: int) -> int:
        """Bytes of the per-thread buffers (scan tapes, stacked values) one thread holds for a
        call of runtime count ``n_steps``: each lane vector is ``lanes`` elements."""
        total = 0
        for dtype, rows, size in self.tapes:
            n = int(n_steps) if rows == "n_steps" else int(rows)
            item = np.dtype(self.float_dtype if dtype == "bool" else dtype).itemsize  # masks: float-wide lanes
            total += n * size * self.lanes * item
        return total

    @staticmethod
    def _out_shape(port, C: int, n_steps: int) -> tuple[int, ...]:
        return (C,) + ((int(n_steps),) if port.rows else ()) + port.shape

    def ffi(self, lane_args, shared_args, n_steps: int, threads: int | None = None):
        """Call through ``jax.ffi`` (traceable): lane args (C, ...), shared args as ports say
        (the constant tables are appended here)."""
        args = list(lane_args) + list(shared_args) + [jnp.asarray(c) for c in self.constants]
        C = int(jnp.shape(args[0])[0])
        out_types = [jax.ShapeDtypeStruct(self._out_shape(p, C, n_steps), jnp.dtype(p.dtype)) for p in self.outputs]
        call = jax.ffi.ffi_call(self.target, out_types)
        outs = call(*args, n_steps=np.int64(n_steps), threads=np.int64(threads or default_threads()))
        return jax.tree_util.tree_unflatten(self.out_tree, outs)

    def numpy(self, lane_args, shared_args, n_steps: int, threads: int | None = None):
        """Call the library directly with numpy arrays (no XLA; used by benchmarks)."""
        import ctypes

        args = [np.ascontiguousarray(a, dtype=p.dtype)
                for a, p in zip(list(lane_args) + list(shared_args) + list(self.constants), self.inputs, strict=True)]
        C = args[0].shape[0]
        outs = [np.empty(self._out_shape(p, C, n_steps), p.dtype) for p in self.outputs]
        ins = (ctypes.c_void_p * len(args))(*[a.ctypes.data for a in args])
        ots = (ctypes.c_void_p * len(outs))(*[o.ctypes.data for o in outs])
        rc = build.load(self.library).snakejax_run(C, ctypes.cast(ins, ctypes.c_void_p),
                                                   ctypes.cast(ots, ctypes.c_void_p), int(n_steps),
                                                   int(threads or default_threads()))
        if rc != 0:
            raise RuntimeError(f"snakejax kernel returned {rc}")
        return jax.tree_util.tree_unflatten(self.out_tree, outs)


def lanes_for(dtype) -> int:
    return build.vector_bytes() // jnp.dtype(dtype).itemsize


def generate(fn, lane_examples, shared_examples, dtype):
    """Trace ``fn(*lane, *shared)`` for one candidate and lower it.

    Returns ``(group_source, inputs, outputs, out_tree, tapes, constants)``: ``inputs`` ends
    with the ports of the lifted constant tables, whose values are ``constants``.
    """
    with _kernel_trace():
        closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(*lane_examples, *shared_examples)
    from jax._src.interpreters import partial_eval as pe

    jaxpr, used = pe.dce_jaxpr(closed.jaxpr, [True] * len(closed.jaxpr.outvars), instantiate=True)
    if not all(used):  # keep every input port (the caller passes them all)
        jaxpr, _ = pe.dce_jaxpr(closed.jaxpr, [True] * len(closed.jaxpr.outvars), instantiate=[True] * len(used))
    closed = jax.extend.core.ClosedJaxpr(jaxpr, closed.consts)
    ports = []
    for x in lane_examples:
        ports.append(codegen.Port(tuple(np.shape(x)), str(jnp.asarray(x).dtype), True))
    for x in shared_examples:
        ports.append(codegen.Port(tuple(np.shape(x)), str(jnp.asarray(x).dtype), False))
    src, outputs, n_runtime, tapes, tables = codegen.lower_function(closed, ports, jnp.dtype(dtype).name)
    if n_runtime < 1:
        raise codegen.UnsupportedPrimitive("no step loop of the runtime length (codegen.RUNTIME_LENGTH) was found")
    out_tree = jax.tree_util.tree_structure(out_shape)
    ports += [port for port, _ in tables]
    return src, ports, outputs, out_tree, tapes, tuple(values for _, values in tables)


def make_kernel(fn, lane_examples, shared_examples, dtype) -> Kernel:
    """Generate, build (cached) and register the kernel of ``fn``."""
    build.require_compiler()  # before the seconds of tracing and lowering
    src, ins, outs, tree, tapes, constants = generate(fn, lane_examples, shared_examples, dtype)
    lanes = lanes_for(dtype)
    bits = 8 * jnp.dtype(dtype).itemsize
    t0 = time.perf_counter()
    try:  # glibc's libmvec for sin, cos, exp, ...; without it, libm per lane
        source = build.compose(src, ins, outs, lanes, bits, mvec=True)
        lib = build.build(source, libs=("-lmvec", "-lm"))
    except build.KernelUnavailable:  # the compiler is there (checked above): retry without libmvec
        source = build.compose(src, ins, outs, lanes, bits, mvec=False)
        lib = build.build(source, libs=("-lm",))
    seconds = time.perf_counter() - t0
    target = _register(str(lib))
    return Kernel(target=target, library=str(lib), lanes=lanes, inputs=tuple(ins), outputs=tuple(outs),
                  out_tree=tree, source=source, build_seconds=seconds, tapes=tuple(tapes),
                  float_dtype=jnp.dtype(dtype).name, constants=constants)


@functools.lru_cache(maxsize=64)
def _register(path: str) -> str:
    lib = build.load(path)
    name = "snakejax_" + os.path.basename(path).split("_", 1)[1].split(".")[0]
    jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(lib.snakejax_ffi), platform="cpu")
    return name
