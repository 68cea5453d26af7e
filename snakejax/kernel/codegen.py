"""Lower a jaxpr to straight-line C++ over SIMD lanes.

Every value of the jaxpr becomes, element by element, a C++ variable holding one SIMD vector
of ``lanes`` candidates (GCC vector extensions, so the same source builds for AVX2, AVX-512
or SSE).  Shape operations (slice, reshape, squeeze, stack, transpose, broadcast) cost
nothing: they only rearrange the Python table of element names.  Elementwise primitives
become one statement per element; reductions and small ``dot_general`` become sums written
out in index order.  ``scan`` becomes a ``for`` loop over its carries; ``jit``,
``custom_jvp_call``, ``custom_vjp_call`` and ``checkpoint`` are inlined; ``cond`` with a
per-candidate index evaluates every branch and selects per lane.

The scan whose length equals :data:`RUNTIME_LENGTH` runs for a runtime count (the kernel's
``n_steps``), so one build serves every horizon; constants are read from tables passed at run
time (:meth:`Lowering.const`), so one build serves every value of them too.

A primitive without a rule raises :class:`UnsupportedPrimitive` naming it; nothing is
silently approximated.  Semantics follow XLA's: ``max``/``min`` propagate NaN, float→int
conversion truncates, ``rem`` is C's ``fmod``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from jax.extend import core as jcore

RUNTIME_LENGTH = 1_000_003
"""Sentinel scan length: a scan this long loops ``n_steps`` times, a runtime argument."""


class UnsupportedPrimitive(NotImplementedError):
    """The jaxpr uses a primitive (or a form of one) the lowering has no rule for."""


# dtype name -> (C scalar type, C vector type name)
SCALAR = {
    "float32": "float",
    "float64": "double",
    "int32": "int32_t",
    "uint32": "uint32_t",
    "int64": "int64_t",
    "uint64": "uint64_t",
    "bool": None,  # a mask vector: all-ones or zero per lane, as wide as the kernel's float
}
VEC = {"float32": "vf32", "float64": "vf64", "int32": "vi32", "uint32": "vu32", "int64": "vi64", "uint64": "vu64",
       "bool": "vmask"}
WIDTH = {"float32": 4, "float64": 8, "int32": 4, "uint32": 4, "int64": 8, "uint64": 8}
SIGNED_MASK = {4: "vi32", 8: "vi64"}

UNARY_FLOAT_FN = {  # primitive -> runtime helper applying libm per lane (vectorised by the compiler where it can)
    "sqrt": "vsqrt", "exp": "vexp", "log": "vlog", "sin": "vsin", "cos": "vcos", "tan": "vtan", "tanh": "vtanh",
    "asin": "vasin", "acos": "vacos", "atan": "vatan", "log1p": "vlog1p", "expm1": "vexpm1", "floor": "vfloor",
    "ceil": "vceil", "round": "vround", "exp2": "vexp2", "cbrt": "vcbrt", "erf": "verf",
}
BINARY_OP = {"add": "+", "sub": "-", "mul": "*", "div": "/"}
COMPARE = {"eq": "==", "ne": "!=", "lt": "<", "le": "<=", "gt": ">", "ge": ">="}
BITWISE = {"and": "&", "or": "|", "xor": "^"}
REDUCE = {"reduce_sum": "{a} + {b}", "reduce_max": "vmax({a}, {b})", "reduce_min": "vmin({a}, {b})",
          "reduce_prod": "{a} * {b}", "reduce_and": "{a} & {b}", "reduce_or": "{a} | {b}"}
INLINE = {"jit": "jaxpr", "pjit": "jaxpr", "closed_call": "call_jaxpr", "core_call": "call_jaxpr",
          "custom_jvp_call": "call_jaxpr", "custom_vjp_call": "call_jaxpr", "custom_vjp_call_jaxpr": "fun_jaxpr",
          "checkpoint": "jaxpr", "remat": "jaxpr", "remat2": "jaxpr", "custom_lin": None}


@dataclasses.dataclass
class Value:
    """An array of the jaxpr: a table of C element expressions and its dtype name."""

    names: np.ndarray  # object array of str, the array's shape
    dtype: str


@dataclasses.dataclass
class Stacked:
    """A scan's stacked output (or a stacked input materialised for a scan): ``length`` rows
    of ``shape`` in a per-thread buffer of lane vectors, row-major.  Only scans read it (as
    ``xs``, forwards or in reverse) or the kernel outputs it; any other use is refused."""

    buffer: str
    length: str  # a C expression: "n_steps" for the runtime loop, else a number
    shape: tuple[int, ...]  # one row
    dtype: str

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))


def _jaxpr(x):
    """(Jaxpr, consts) of a ClosedJaxpr or Jaxpr parameter."""
    if hasattr(x, "consts"):
        return x.jaxpr, list(x.consts)
    return x, []


class Lowering:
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

        Numbers other than the :func:`_plain` ones are *lifted*: the source reads them from a
        per-dtype table that the caller passes as a shared input (:attr:`lifted`), so kernels
        that differ only in constants (another march time, cycle count, stiffer spring…) have
        the same source and share one build.  Plain numbers and masks stay literal, so the
        compiler still folds the identities (``x·1``, a select on a known mask).  Types wider
        than the kernel's float stay literal too (a float32 kernel is called where 64-bit
        arrays may not exist: ``jax_enable_x64`` off).
        """
        dtype = str(dtype)
        if dtype not in VEC:
            raise UnsupportedPrimitive(f"constant of dtype {dtype}")
        arr = np.asarray(value, dtype=np.dtype(dtype) if dtype != "bool" else bool)
        lift = dtype != "bool" and WIDTH[dtype] <= self.mask_width and not _plain(arr.item(), dtype)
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
            expr = f"{_TABLE}{dtype}[{len(table)}]"
            table.append(arr.item())
        elif dtype in ("float32", "float64"):
            expr = f"splat<{VEC[dtype]}>({_float_literal(arr.item(), dtype)})"
        else:
            suffix = {"int32": "", "uint32": "u", "int64": "LL", "uint64": "ULL"}[dtype]
            v = int(arr.item())
            # The most negative value has no literal of its own type (its magnitude overflows).
            lit = _INT_MIN_NAMES.get((dtype, v), f"({SCALAR[dtype]})({v}{suffix})")
            expr = f"splat<{VEC[dtype]}>({lit})"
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
            key = INLINE[name]
            if key is None or key not in p:
                raise UnsupportedPrimitive(name)
            jaxpr, consts = _jaxpr(p[key])
            return self.lower(jaxpr, consts, ins)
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

    def _need_float(self, name, ins):
        if ins[0].dtype not in ("float32", "float64"):
            raise UnsupportedPrimitive(f"{name} on {ins[0].dtype}")

    def elementwise(self, ins: list[Value], out_aval, fn) -> Value:
        shape = tuple(out_aval.shape)
        dtype = str(out_aval.dtype)
        arrays = [np.broadcast_to(v.names, shape) for v in ins]
        out = np.empty(shape, object)
        for idx in np.ndindex(shape):
            out[idx] = self.let(dtype, fn(*(a[idx] for a in arrays)))
        return Value(out, dtype)

    # -- elementwise rules ---------------------------------------------------------------------------------------
    def p_add_any(self, ins, p, out):
        """Cotangent accumulation; a zero term (instantiated by AD) is dropped, element by
        element (exact up to the sign of a zero gradient)."""
        shape, dtype = tuple(out[0].shape), str(out[0].dtype)
        zero = self.const(0, dtype)
        a, b = (np.broadcast_to(v.names, shape) for v in ins)
        res = np.empty(shape, object)
        for idx in np.ndindex(shape):
            x, y = a[idx], b[idx]
            res[idx] = y if x == zero else x if y == zero else self.let(dtype, f"{x} + {y}")
        return Value(res, dtype)

    def p_div(self, ins, p, out):
        """``a / b``; by a constant power of two, ``a · (1/b)`` (the same correctly rounded
        value, and what the compiler did itself while constants were literals)."""
        dtype = str(out[0].dtype)

        def div(a, b):
            c = self.known.get(b)
            if dtype in ("float32", "float64") and c is not None and math.isfinite(c) and c != 0:
                mant, exp = math.frexp(c)
                info = np.finfo(dtype)
                if abs(mant) == 0.5 and info.tiny <= 2.0 ** (1 - exp) <= info.max:
                    return f"{a} * {self.const(1.0 / c, dtype)}"
            return f"{a} / {b}"

        return [self.elementwise(ins, out[0], div)]

    def p_neg(self, ins, p, out):
        return [self.elementwise(ins, out[0], lambda a: f"-{a}")]

    def p_not(self, ins, p, out):
        return [self.elementwise(ins, out[0], lambda a: f"~{a}")]

    def p_max(self, ins, p, out):
        return [self.elementwise(ins, out[0], lambda a, b: f"vmax({a}, {b})")]

    def p_min(self, ins, p, out):
        return [self.elementwise(ins, out[0], lambda a, b: f"vmin({a}, {b})")]

    def p_abs(self, ins, p, out):
        return [self.elementwise(ins, out[0], lambda a: f"vabs({a})")]

    def p_sign(self, ins, p, out):
        return [self.elementwise(ins, out[0], lambda a: f"vsign({a})")]

    def p_rsqrt(self, ins, p, out):
        self._need_float("rsqrt", ins)
        one = self.const(1, ins[0].dtype)
        return [self.elementwise(ins, out[0], lambda a: f"{one} / vsqrt({a})")]

    def p_logistic(self, ins, p, out):
        self._need_float("logistic", ins)
        one = self.const(1, ins[0].dtype)
        return [self.elementwise(ins, out[0], lambda a: f"{one} / ({one} + vexp(-{a}))")]

    def p_square(self, ins, p, out):
        return [self.elementwise(ins, out[0], lambda a: f"{a} * {a}")]

    def p_atan2(self, ins, p, out):
        return [self.elementwise(ins, out[0], lambda a, b: f"vatan2({a}, {b})")]

    def p_pow(self, ins, p, out):
        if ins[1].dtype not in ("float32", "float64"):
            raise UnsupportedPrimitive("pow with an integer exponent array")
        return [self.elementwise(ins, out[0], lambda a, b: f"vpow({a}, {b})")]

    def p_rem(self, ins, p, out):
        if ins[0].dtype in ("float32", "float64"):
            return [self.elementwise(ins, out[0], lambda a, b: f"vfmod({a}, {b})")]
        return [self.elementwise(ins, out[0], lambda a, b: f"{a} % {b}")]

    def p_integer_pow(self, ins, p, out):
        y = int(p["y"])
        dtype = ins[0].dtype
        shape = tuple(out[0].shape)
        res = np.empty(shape, object)
        for idx in np.ndindex(shape):
            x = ins[0].names[idx]
            acc = None
            base, e = x, abs(y)
            while e:  # exponentiation by squaring, as XLA does
                if e & 1:
                    acc = base if acc is None else self.let(dtype, f"{acc} * {base}")
                e >>= 1
                if e:
                    base = self.let(dtype, f"{base} * {base}")
            acc = self.const(1, dtype) if acc is None else acc
            res[idx] = self.let(dtype, f"{self.const(1, dtype)} / {acc}") if y < 0 else acc
        return [Value(res, dtype)]

    def p_is_finite(self, ins, p, out):
        w = WIDTH[ins[0].dtype]
        return [self.elementwise(ins, out[0], lambda a: self.to_mask(f"({a} - {a}) == ({a} - {a})", w))]

    def p_clamp(self, ins, p, out):
        return [self.elementwise(ins, out[0], lambda lo, x, hi: f"vmin(vmax({x}, {lo}), {hi})")]

    def p_nextafter(self, ins, p, out):
        raise UnsupportedPrimitive("nextafter")

    def p_select_n(self, ins, p, out):
        pred, cases = ins[0], ins[1:]
        dtype = cases[0].dtype
        if pred.dtype == "bool":
            if len(cases) != 2:
                raise UnsupportedPrimitive("select_n with a bool predicate and more than two cases")
            return [self.elementwise(ins, out[0],
                                     lambda m, a, b: f"{self.mask_for(m, dtype)} ? {b} : {a}")]

        def sel(i, *cs):
            expr = cs[0]
            for k in range(1, len(cs)):
                m = self.to_mask(f"{i} == {self.const(k, pred.dtype)}", WIDTH[pred.dtype])
                expr = f"({self.mask_for(m, dtype)} ? {cs[k]} : {expr})"
            return expr

        return [self.elementwise(ins, out[0], sel)]

    def p_convert_element_type(self, ins, p, out):
        src, dst = ins[0].dtype, str(p["new_dtype"])
        if dst not in VEC:
            raise UnsupportedPrimitive(f"convert_element_type to {dst}")
        if src == dst:
            return [Value(ins[0].names.copy(), dst)]
        if src == "bool":
            one, zero = self.const(1, dst), self.const(0, dst)
            return [self.elementwise(ins, out[0], lambda a: f"{self.mask_for(a, dst)} ? {one} : {zero}")]
        if dst == "bool":
            zero = self.const(0, src)
            return [self.elementwise(ins, out[0], lambda a: self.to_mask(f"{a} != {zero}", WIDTH[src]))]
        return [self.elementwise(ins, out[0], lambda a: f"__builtin_convertvector({a}, {VEC[dst]})")]

    def p_bitcast_convert_type(self, ins, p, out):
        src, dst = ins[0].dtype, str(p["new_dtype"])
        if dst not in VEC or src == "bool" or dst == "bool" or WIDTH[src] != WIDTH[dst]:
            raise UnsupportedPrimitive(f"bitcast_convert_type {src} -> {dst}")
        return [self.elementwise(ins, out[0], lambda a: f"({VEC[dst]})({a})")]

    def _shift(self, ins, out, op, unsigned):
        dtype = ins[0].dtype
        if dtype not in ("int32", "uint32", "int64", "uint64"):
            raise UnsupportedPrimitive(f"shift on {dtype}")
        if unsigned and dtype.startswith("int"):
            u = "vu" + dtype[3:]
            return [self.elementwise(ins, out[0], lambda a, b: f"({VEC[dtype]})(({u})({a}) {op} ({u})({b}))")]
        return [self.elementwise(ins, out[0], lambda a, b: f"{a} {op} {b}")]

    def p_shift_left(self, ins, p, out):
        return self._shift(ins, out, "<<", False)

    def p_shift_right_logical(self, ins, p, out):
        return self._shift(ins, out, ">>", True)

    def p_shift_right_arithmetic(self, ins, p, out):
        dtype = ins[0].dtype
        if dtype.startswith("uint"):
            s = "vi" + dtype[4:]
            return [self.elementwise(ins, out[0], lambda a, b: f"({VEC[dtype]})(({s})({a}) >> ({s})({b}))")]
        return self._shift(ins, out, ">>", False)

    # -- shapes (no code) ----------------------------------------------------------------------------------------
    def p_squeeze(self, ins, p, out):
        return [Value(np.reshape(ins[0].names, out[0].shape), ins[0].dtype)]

    def p_reshape(self, ins, p, out):
        if p.get("dimensions") not in (None, ()):
            raise UnsupportedPrimitive("reshape with dimensions")
        return [Value(np.reshape(ins[0].names, out[0].shape), ins[0].dtype)]

    def p_expand_dims(self, ins, p, out):
        return [Value(np.reshape(ins[0].names, out[0].shape), ins[0].dtype)]

    def p_broadcast_in_dim(self, ins, p, out):
        shape, dims = tuple(p["shape"]), tuple(p["broadcast_dimensions"])
        x = ins[0].names
        view = np.reshape(x, [x.shape[dims.index(i)] if i in dims else 1 for i in range(len(shape))])
        return [Value(np.array(np.broadcast_to(view, shape)), ins[0].dtype)]

    def p_transpose(self, ins, p, out):
        return [Value(np.transpose(ins[0].names, p["permutation"]), ins[0].dtype)]

    def p_slice(self, ins, p, out):
        strides = p.get("strides") or (1,) * len(p["start_indices"])
        idx = tuple(slice(s, e, k) for s, e, k in zip(p["start_indices"], p["limit_indices"], strides, strict=True))
        return [Value(ins[0].names[idx], ins[0].dtype)]

    def p_concatenate(self, ins, p, out):
        return [Value(np.concatenate([v.names for v in ins], axis=p["dimension"]), out[0].dtype.name)]

    def p_stack(self, ins, p, out):
        return [Value(np.stack([v.names for v in ins], axis=p["axis"]), out[0].dtype.name)]

    def p_unstack(self, ins, p, out):
        x = ins[0].names
        return [Value(np.array(np.take(x, i, axis=p["axis"]), dtype=object), ins[0].dtype)
                for i in range(x.shape[p["axis"]])]

    def p_split(self, ins, p, out):
        edges = np.cumsum(p["sizes"])[:-1]
        return [Value(a, ins[0].dtype) for a in np.split(ins[0].names, edges, axis=p["axis"])]

    def p_rev(self, ins, p, out):
        x = ins[0].names
        idx = tuple(slice(None, None, -1) if i in p["dimensions"] else slice(None) for i in range(x.ndim))
        return [Value(x[idx], ins[0].dtype)]

    def p_iota(self, ins, p, out):
        shape, dim = tuple(p["shape"]), p["dimension"]
        vals = np.broadcast_to(np.reshape(np.arange(shape[dim]), [-1 if i == dim else 1 for i in range(len(shape))]),
                               shape).astype(p["dtype"])
        return [self.const_value(vals)]

    def p_empty2(self, ins, p, out):  # an uninitialised array (scan transposes start from it): zeros
        return [self.const_value(np.zeros(out[0].shape, out[0].dtype))]

    p_empty = p_empty2

    def p_pvary(self, ins, p, out):
        return ins

    def p_copy(self, ins, p, out):
        return [ins[0]]

    p_copy_p = p_copy

    def p_optimization_barrier(self, ins, p, out):
        return ins

    def p_pad(self, ins, p, out):
        x, pv = ins[0].names, ins[1].names[()]
        cfg = p["padding_config"]
        if any(interior for _, _, interior in cfg) or any(lo < 0 or hi < 0 for lo, hi, _ in cfg):
            raise UnsupportedPrimitive("pad with interior or negative padding")
        res = np.full(out[0].shape, pv, object)
        res[tuple(slice(lo, lo + n) for (lo, _, _), n in zip(cfg, x.shape, strict=True))] = x
        return [Value(res, ins[0].dtype)]

    # -- reductions ----------------------------------------------------------------------------------------------
    def _reduce(self, ins, p, out, combine):
        x, axes = ins[0].names, tuple(p["axes"])
        dtype = str(out[0].dtype)
        moved = np.moveaxis(x, axes, tuple(range(len(axes))))
        flat = np.reshape(moved, (-1,) + moved.shape[len(axes):])
        res = np.empty(flat.shape[1:], object)
        for idx in np.ndindex(res.shape):
            acc = flat[(0,) + idx]
            for k in range(1, flat.shape[0]):
                acc = self.let(dtype, combine(acc, flat[(k,) + idx]))
            res[idx] = acc
        return [Value(res, dtype)]

    def p_dot_general(self, ins, p, out):
        (lc, rc), (lb, rb) = p["dimension_numbers"]
        a, b = ins[0].names, ins[1].names
        dtype = str(out[0].dtype)
        if ins[0].dtype != dtype or ins[1].dtype != dtype:
            raise UnsupportedPrimitive("dot_general with mixed dtypes")
        lf = [d for d in range(a.ndim) if d not in lc and d not in lb]
        rf = [d for d in range(b.ndim) if d not in rc and d not in rb]
        A = np.transpose(a, list(lb) + lf + list(lc))
        B = np.transpose(b, list(rb) + rf + list(rc))
        nb, nc = len(lb), len(lc)
        csh = A.shape[A.ndim - nc:]
        res = np.empty(out[0].shape, object)
        for idx in np.ndindex(res.shape):
            bi, li, ri = idx[:nb], idx[nb:nb + len(lf)], idx[nb + len(lf):]
            terms = [f"{A[bi + li + c]} * {B[bi + ri + c]}" for c in np.ndindex(csh)]
            acc = self.let(dtype, terms[0]) if terms else self.const(0, dtype)
            for t in terms[1:]:
                acc = self.let(dtype, f"{acc} + {t}")
            res[idx] = acc
        return [Value(res, dtype)]

    # -- control flow --------------------------------------------------------------------------------------------
    def p_cond(self, ins, p, out):
        """Each branch runs only if some lane of the group takes it; lanes then select."""
        index, ops = ins[0], ins[1:]
        branches = p["branches"]
        if len(branches) == 1:
            return self.lower(*_jaxpr(branches[0]), ops)
        i = index.names[()]
        masks = []
        for b in range(len(branches)):
            if index.dtype == "bool":
                masks.append(i if b else f"~{i}")
            else:
                masks.append(self.let("bool", self.to_mask(f"{i} == {self.const(b, index.dtype)}", WIDTH[index.dtype])))
        slots = []  # per branch, per output: element variables assigned inside the branch
        for b, br in enumerate(branches):
            outs = []
            for av in out:
                dtype = str(av.dtype)
                names = np.empty(tuple(av.shape), object)
                for idx in np.ndindex(names.shape):
                    names[idx] = self.fresh("r")
                    self.emit(f"{VEC[dtype]} {names[idx]}{{}};")
                outs.append(Value(names, dtype))
            self.emit(f"if (any_lane({masks[b]})) {{")
            self.depth += 1
            res = self.lower(*_jaxpr(br), ops)
            for slot, r in zip(outs, res, strict=True):
                for idx in np.ndindex(slot.names.shape):
                    self.emit(f"{slot.names[idx]} = {r.names[idx]};")
            self.depth -= 1
            self.emit("}")
            slots.append(outs)
        merged = []
        for k, av in enumerate(out):
            dtype = str(av.dtype)
            res = np.empty(tuple(av.shape), object)
            for idx in np.ndindex(res.shape):
                expr = slots[0][k].names[idx]
                for b in range(1, len(branches)):
                    expr = f"({self.mask_for(masks[b], dtype)} ? {slots[b][k].names[idx]} : {expr})"
                res[idx] = self.let(dtype, expr)
            merged.append(Value(res, dtype))
        return merged

    def buffer(self, dtype: str, rows: str, size: int) -> str:
        """A per-thread buffer of ``rows × size`` lane vectors (allocated once, grown as needed)."""
        name = self.fresh("tape")
        self.tapes.append((dtype, rows, size))
        self.emit(f"static thread_local std::vector<{VEC[dtype]}> {name}_v;")
        self.emit(f"if ({name}_v.size() < (size_t)({rows}) * {size}) {name}_v.resize((size_t)({rows}) * {size});")
        # One pointer per buffer: thread_local storage read once, not per access.
        self.emit(f"{VEC[dtype]}* __restrict {name} = {name}_v.data();")
        return name

    def stack(self, v: Value) -> Stacked:
        """Materialise a static (length, ...) array as a :class:`Stacked` for a scan to read."""
        length = v.names.shape[0]
        s = Stacked("", str(length), tuple(v.names.shape[1:]), v.dtype)
        s.buffer = self.buffer(v.dtype, str(length), s.size)
        for r in range(length):
            for e, idx in enumerate(np.ndindex(s.shape)):
                self.emit(f"{s.buffer}[{r * s.size + e}] = {v.names[(r,) + idx]};")
        return s

    def p_scan(self, ins, p, out):
        """A ``for`` loop over the carries; ``xs`` and stacked ``ys`` live in per-thread
        buffers (row ``i`` or, for a reverse scan, ``length − 1 − i``)."""
        jaxpr, consts = _jaxpr(p["jaxpr"])
        nc, ncar, length = p["num_consts"], p["num_carry"], int(p["length"])
        reverse = bool(p.get("reverse"))
        cvals, init, xs = ins[:nc], ins[nc:nc + ncar], ins[nc + ncar:]
        if any(isinstance(v, Stacked) for v in list(cvals) + list(init)):
            raise UnsupportedPrimitive("a stacked scan output used as a scan's constant or carry")
        runtime = length == RUNTIME_LENGTH
        if runtime:
            self.runtime_loops += 1
        bound = "n_steps" if runtime else str(length)
        xs = [x if isinstance(x, Stacked) else self.stack(x) for x in xs]
        for x in xs:
            if x.length != bound:
                raise UnsupportedPrimitive(f"scan of length {bound} over xs of {x.length} rows")
        carries = []
        for v in init:
            names = np.empty(v.names.shape, object)
            for idx in np.ndindex(v.names.shape):
                names[idx] = self.fresh("c")
                self.emit(f"{VEC[v.dtype]} {names[idx]} = {v.names[idx]};")
            carries.append(Value(names, v.dtype))
        ys_avals = out[ncar:]
        ys_store = []
        for a in ys_avals:
            if length == 1:  # stacked over one row: plain values
                names = np.empty(tuple(a.shape), object)
                for idx in np.ndindex(names.shape):
                    names[idx] = self.fresh("y")
                    self.emit(f"{VEC[str(a.dtype)]} {names[idx]};")
                ys_store.append(Value(names, str(a.dtype)))
            else:
                st = Stacked("", bound, tuple(a.shape[1:]), str(a.dtype))
                st.buffer = self.buffer(st.dtype, bound, st.size)
                ys_store.append(st)
        it = self.fresh("it")
        self.emit(f"for (int64_t {it} = 0; {it} < {bound}; ++{it}) {{")
        self.depth += 1
        row = f"({bound} - 1 - {it})" if reverse else it
        xs_vals = []
        for x in xs:
            names = np.empty(x.shape, object)
            for e, idx in enumerate(np.ndindex(x.shape)):
                names[idx] = self.let(x.dtype, f"{x.buffer}[{row} * {x.size} + {e}]")
            xs_vals.append(Value(names, x.dtype))
        body_out = self.lower(jaxpr, consts, list(cvals) + carries + xs_vals)
        new_c, ys = body_out[:ncar], body_out[ncar:]
        # Stacked outputs first: they may name a carry, which is reassigned below.
        for store, y in zip(ys_store, ys, strict=True):
            if isinstance(y, Stacked):
                raise UnsupportedPrimitive("a scan body returning a stacked value")
            if isinstance(store, Stacked):
                for e, idx in enumerate(np.ndindex(y.names.shape)):
                    self.emit(f"{store.buffer}[{row} * {store.size} + {e}] = {y.names[idx]};")
                continue
            for idx in np.ndindex(y.names.shape):
                self.emit(f"{store.names[(0,) + idx]} = {y.names[idx]};")
        tmps = []
        for c, n in zip(carries, new_c, strict=True):
            t = np.empty(c.names.shape, object)
            for idx in np.ndindex(t.shape):
                t[idx] = self.let(c.dtype, n.names[idx])
            tmps.append(t)
        for c, t in zip(carries, tmps, strict=True):
            for idx in np.ndindex(t.shape):
                self.emit(f"{c.names[idx]} = {t[idx]};")
        self.depth -= 1
        self.emit("}")
        return carries + ys_store


_INT_MIN_NAMES = {("int32", -(2**31)): "INT32_MIN", ("int64", -(2**63)): "INT64_MIN"}

_PLAIN_FLOATS = {d: (0.0, 0.5, -0.5, 1.0, -1.0, float(np.asarray(1 / 6, d))) for d in ("float32", "float64")}


def _plain(x, dtype: str) -> bool:
    """Whether a constant stays a literal: 0 for integers; for floats 0, ±1, ±1/2 and 1/6 (the
    engine's own coefficients, used hundreds of times in a step: one table entry per use would
    crowd the L1 cache, measured 5 % slower) and tiny guards (|x| ≤ 1e-20)."""
    if dtype not in _PLAIN_FLOATS:
        return x == 0
    return x in _PLAIN_FLOATS[dtype] or abs(x) <= 1e-20


_TABLE = "ktable_"
"""Prefix of the per-dtype constant tables' pointers in the generated source."""


def _float_literal(x: float, dtype: str) -> str:
    s = "f" if dtype == "float32" else ""
    if math.isnan(x):
        return f"__builtin_nan{s}(\"\")"
    if math.isinf(x):
        return ("-" if x < 0 else "") + f"__builtin_inf{s}()"
    return float.hex(float(x)) + s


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
    its own (see :meth:`Lowering.const`; the source itself holds only the :func:`_plain` values).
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
        tables.append(f"  const {vec}* __restrict {_TABLE}{dtype} = (const {vec}*)in[{len(inputs) + j}];")
        constants.append((Port((len(values),), dtype, False), np.asarray(values, dtype)))
    body = "\n".join(tables + low.consts + low.lines)
    src = (f"static void {name}(const void* const* in, void* const* out, int64_t n_steps) {{\n"
           f"  (void)n_steps;\n{body}\n}}\n")
    return src, outputs, low.runtime_loops, tuple(low.tapes), tuple(constants)
