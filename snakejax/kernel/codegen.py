"""Lower a jaxpr to straight-line C++ over SIMD lanes.

Every value of the jaxpr becomes, element by element, a C++ variable holding one SIMD vector
of ``lanes`` candidates (GCC vector extensions, so the same source builds for AVX2, AVX-512
or SSE).  :class:`Lowering` walks the jaxpr and dispatches each equation to its rule: the
array rules (:mod:`snakejax.kernel.arrays`: elementwise, shape, reduction and ``dot_general``)
and the control-flow rules (:mod:`snakejax.kernel.controlflow`: inlined calls, ``cond``,
``scan``); :func:`lower_function` wraps one lowered jaxpr as the kernel's group function over
its input and output :class:`Port`s.  The C++ types, operator tables and literal spelling are
:mod:`snakejax.kernel.cxx`'s.

The scan whose length equals :data:`RUNTIME_LENGTH` runs for a runtime count (the kernel's
``n_steps``), so one build serves every horizon; constants are read from tables passed at run
time (:meth:`Lowering.const`), so one build serves every value of them too.

A primitive without a rule raises :class:`UnsupportedPrimitive` naming it; nothing is
silently approximated.  Semantics follow XLA's: ``max``/``min`` propagate NaN, float→int
conversion truncates, ``rem`` is C's ``fmod``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from jax.extend import core as jcore

from .arrays import ArrayRules
from .controlflow import INLINE, RUNTIME_LENGTH, ControlFlowRules
from .cxx import (
    BINARY_OP,
    BITWISE,
    COMPARE,
    REDUCE,
    SCALAR,
    SIGNED_MASK,
    TABLE,
    UNARY_FLOAT_FN,
    VEC,
    WIDTH,
    Stacked,
    UnsupportedPrimitive,
    Value,
    float_literal,
    int_literal,
    is_plain,
)

__all__ = [
    "BINARY_OP", "BITWISE", "COMPARE", "INLINE", "REDUCE", "RUNTIME_LENGTH", "SCALAR", "SIGNED_MASK", "UNARY_FLOAT_FN",
    "VEC", "WIDTH", "Lowering", "Port", "Stacked", "UnsupportedPrimitive", "Value", "lower_function",
]


class Lowering(ArrayRules, ControlFlowRules):
    """Emit C++ statements for jaxprs; ``float_dtype`` sets the mask width."""

    def __init__(self, float_dtype: str):
        self.tapes: list[tuple[str, str, int]] = []  # per buffer: dtype, rows (C expression), row size
        self.float_dtype = float_dtype
        self.mask_width = WIDTH[float_dtype]
        self.lines: list[str] = []
        self.consts: list[str] = []
        self._const_names: dict[tuple, str] = {}
        self.lifted: dict[str, list] = {}  # dtype -> values read from that dtype's constant table
        self.known: dict[str, object] = {}  # constant's name -> its value
        self._n = 0
        self.depth = 1
        self.runtime_loops = 0

    # -- emission ------------------------------------------------------------------------------------------------
    def fresh(self, prefix="v") -> str:
        self._n += 1
        return f"{prefix}{self._n}"

    def emit(self, line: str):
        self.lines.append("  " * self.depth + line)

    def let(self, dtype: str, expr: str) -> str:
        name = self.fresh()
        self.emit(f"const {VEC[dtype]} {name} = {expr};")
        return name

    def const(self, value, dtype: str) -> str:
        """A splatted constant (a literal one deduplicated by its bits).

        Numbers other than the plain ones (:func:`~snakejax.kernel.cxx.is_plain`) are *lifted*:
        the source reads them from a per-dtype table that the caller passes as a shared input
        (:attr:`lifted`), so kernels that differ only in constants (another march time, cycle
        count, stiffer spring…) have the same source and share one build.  Plain numbers and
        masks stay literal, so the compiler still folds the identities (``x·1``, a select on a
        known mask).  Types wider than the kernel's float stay literal too (a float32 kernel is
        called where 64-bit arrays may not exist: ``jax_enable_x64`` off).
        """
        dtype = str(dtype)
        if dtype not in VEC:
            raise UnsupportedPrimitive(f"constant of dtype {dtype}")
        arr = np.asarray(value, dtype=np.dtype(dtype) if dtype != "bool" else bool)
        lift = dtype != "bool" and WIDTH[dtype] <= self.mask_width and not is_plain(arr.item(), dtype)
        # A lifted constant gets a table entry per occurrence, never shared by value: equal
        # values in one configuration and unequal ones in another must give the same source.
        key = (dtype, arr.tobytes())
        if not lift and key in self._const_names:
            return self._const_names[key]
        name = f"k{len(self.consts)}"
        if not lift:
            self._const_names[key] = name
        if dtype == "bool":
            expr = f"splat<vmask>({-1 if bool(arr) else 0})"
        elif lift:
            table = self.lifted.setdefault(dtype, [])
            expr = f"{TABLE}{dtype}[{len(table)}]"
            table.append(arr.item())
        elif dtype in ("float32", "float64"):
            expr = f"splat<{VEC[dtype]}>({float_literal(arr.item(), dtype)})"
        else:
            expr = f"splat<{VEC[dtype]}>({int_literal(int(arr.item()), dtype)})"
        self.consts.append(f"  const {VEC[dtype]} {name} = {expr};")
        self.known[name] = arr.item()
        return name

    def const_value(self, array) -> Value:
        arr = np.asarray(array)
        dtype = str(arr.dtype)
        names = np.empty(arr.shape, object)
        for idx in np.ndindex(arr.shape):
            names[idx] = self.const(arr[idx], dtype)
        return Value(names, dtype)

    # -- masks ---------------------------------------------------------------------------------------------------
    def to_mask(self, expr: str, operand_width: int) -> str:
        """A comparison of ``operand_width``-byte elements as the canonical bool mask."""
        if operand_width == self.mask_width:
            return f"(vmask)({expr})"
        return f"__builtin_convertvector({expr}, vmask)"

    def mask_for(self, mask: str, dtype: str) -> str:
        """The bool mask ``mask`` as a condition for selecting ``dtype`` elements."""
        width = self.mask_width if dtype == "bool" else WIDTH[dtype]
        if width == self.mask_width:
            return mask
        return f"__builtin_convertvector({mask}, {SIGNED_MASK[width]})"

    # -- jaxpr ---------------------------------------------------------------------------------------------------
    def read(self, env, v) -> Value:
        if isinstance(v, jcore.Literal):
            return self.const_value(np.asarray(v.val, dtype=v.aval.dtype))
        x = env[v]
        return x

    def lower(self, jaxpr, consts, args: list[Value]) -> list[Value]:
        env = {}
        for v, c in zip(jaxpr.constvars, consts, strict=True):
            env[v] = c if isinstance(c, Value) else self.const_value(np.asarray(c))
        for v, a in zip(jaxpr.invars, args, strict=True):
            if tuple(v.aval.shape) != a.names.shape:
                raise ValueError(f"lowering: argument shape {a.names.shape} for {v.aval}")
            env[v] = a
        for eqn in jaxpr.eqns:
            ins = [self.read(env, v) for v in eqn.invars]
            if eqn.primitive.name != "scan" and any(isinstance(x, Stacked) for x in ins):
                raise UnsupportedPrimitive(f"{eqn.primitive.name} of a stacked scan output (only scans may read one)")
            outs = self.eqn(eqn, ins)
            for v, o in zip(eqn.outvars, outs, strict=True):
                if isinstance(o, Stacked):
                    env[v] = o
                    continue
                if not isinstance(o, Value):
                    raise AssertionError(f"lowering {eqn.primitive.name} returned {type(o).__name__}")
                if tuple(v.aval.shape) != o.names.shape:
                    raise AssertionError(f"lowering {eqn.primitive.name}: shape {o.names.shape} != {v.aval.shape}")
                env[v] = o
        return [self.read(env, v) for v in jaxpr.outvars]

    def eqn(self, eqn, ins: list[Value]) -> list[Value]:
        name = eqn.primitive.name
        p = eqn.params
        out_avals = [v.aval for v in eqn.outvars]
        if name in INLINE:
            return self.inline(name, p, ins)
        if name == "add_any":
            return [self.p_add_any(ins, p, out_avals)]
        method = getattr(self, "p_" + name, None)
        if method is not None:
            return method(ins, p, out_avals)
        if name in BINARY_OP:
            return [self.elementwise(ins, out_avals[0], lambda a, b: f"{a} {BINARY_OP[name]} {b}")]
        if name in COMPARE:
            w = self.mask_width if ins[0].dtype == "bool" else WIDTH[ins[0].dtype]
            return [self.elementwise(ins, out_avals[0], lambda a, b: self.to_mask(f"{a} {COMPARE[name]} {b}", w))]
        if name in REDUCE:
            return self._reduce(ins, p, out_avals, lambda a, b: REDUCE[name].format(a=a, b=b))
        if name in BITWISE:
            return [self.elementwise(ins, out_avals[0], lambda a, b: f"{a} {BITWISE[name]} {b}")]
        if name in UNARY_FLOAT_FN:
            self._need_float(name, ins)
            return [self.elementwise(ins, out_avals[0], lambda a: f"{UNARY_FLOAT_FN[name]}({a})")]
        raise UnsupportedPrimitive(f"the kernel lowering has no rule for primitive {name!r}")


@dataclasses.dataclass(frozen=True)
class Port:
    """One input or output of the kernel: element count and dtype; inputs are per candidate
    (``lane``) or shared by every candidate."""

    shape: tuple[int, ...]
    dtype: str
    lane: bool = True
    rows: bool = False  # an output with one row per iteration of the runtime loop (records)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))


def lower_function(closed_jaxpr, inputs: list[Port], float_dtype: str, name: str = "kernel_group"):
    """C++ source of ``void name(const void* const* in, void* const* out, int64_t n_steps)``.

    ``in[k]`` holds input k as ``size`` consecutive vectors of lanes (the driver gathers
    candidates into lanes and splats shared inputs); ``out[k]`` receives output k the same
    way.  Returns ``(source, outputs, runtime loops, tapes, constants)``: the output
    :class:`Port`s, how many loops run ``n_steps`` times, each per-thread buffer as ``(dtype,
    rows, size)`` (rows ``"n_steps"`` or a number), and the lifted constant tables as
    ``(Port, values)`` pairs: shared inputs ``in[len(inputs)], ...`` the caller must pass after
    its own (see :meth:`Lowering.const`; the source itself holds only the plain values,
    :func:`~snakejax.kernel.cxx.is_plain`).
    """
    jaxpr, consts = closed_jaxpr.jaxpr, closed_jaxpr.consts
    low = Lowering(float_dtype)
    constants = []
    args = []
    for k, (v, port) in enumerate(zip(jaxpr.invars, inputs, strict=True)):
        if tuple(v.aval.shape) != port.shape or str(v.aval.dtype) != port.dtype:
            raise ValueError(f"input {k}: port {port} does not match {v.aval}")
        names = np.empty(port.shape, object)
        vec = VEC[port.dtype]
        low.emit(f"const {vec}* in{k} = (const {vec}*)in[{k}];")
        for e, idx in enumerate(np.ndindex(port.shape)):
            names[idx] = f"in{k}[{e}]"
        args.append(Value(names, port.dtype))
    # Read every input element once into a local (the compiler keeps them in registers or L1).
    local_args = []
    for a in args:
        names = np.empty(a.names.shape, object)
        for idx in np.ndindex(a.names.shape):
            names[idx] = low.let(a.dtype, a.names[idx])
        local_args.append(Value(names, a.dtype))
    results = low.lower(jaxpr, consts, local_args)
    outputs = []
    for k, r in enumerate(results):
        vec = VEC[r.dtype]
        low.emit(f"{vec}* out{k} = ({vec}*)out[{k}];")
        if isinstance(r, Stacked):  # rows of the runtime loop (records), or a static stack
            rows = r.length if r.length == "n_steps" else int(r.length)
            low.emit(f"for (int64_t e = 0; e < (int64_t)({rows}) * {r.size}; ++e) out{k}[e] = {r.buffer}[e];")
            outputs.append(Port(r.shape, r.dtype, rows=True) if rows == "n_steps" else Port((rows,) + r.shape, r.dtype))
            continue
        for e, idx in enumerate(np.ndindex(r.names.shape)):
            low.emit(f"out{k}[{e}] = {r.names[idx]};")
        outputs.append(Port(tuple(r.names.shape), r.dtype))
    tables = []  # the lifted constants: one shared input per dtype, after the caller's inputs
    for j, (dtype, values) in enumerate(low.lifted.items()):
        vec = VEC[dtype]
        tables.append(f"  const {vec}* __restrict {TABLE}{dtype} = (const {vec}*)in[{len(inputs) + j}];")
        constants.append((Port((len(values),), dtype, False), np.asarray(values, dtype)))
    body = "\n".join(tables + low.consts + low.lines)
    src = (f"static void {name}(const void* const* in, void* const* out, int64_t n_steps) {{\n"
           f"  (void)n_steps;\n{body}\n}}\n")
    return src, outputs, low.runtime_loops, tuple(low.tapes), tuple(constants)
