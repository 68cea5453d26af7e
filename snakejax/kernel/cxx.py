"""The C++ vocabulary of the kernel lowering and how it holds a jaxpr's arrays.

Each dtype the kernel handles maps to a lane-vector type of ``runtime.h`` (:data:`VEC`), whose
lanes are :data:`WIDTH` bytes each; bool arrays are masks as wide as the kernel's float.  The
operator tables give the C++ spelling of the primitives that are one operator or one runtime
helper per element.  :func:`float_literal` and :func:`int_literal` spell a number exactly (hex
floats, no rounding through decimal); :func:`is_plain` says which constants stay literals in
the source rather than entries of the run-time constant tables (:data:`TABLE`).

A jaxpr array is held as a :class:`Value` (a table of C expressions, one per element, each a
lane vector) or, for a scan's stacked rows, a :class:`Stacked` buffer.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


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

TABLE = "ktable_"
"""Prefix of the per-dtype constant tables' pointers in the generated source."""

INT_MIN_NAMES = {("int32", -(2**31)): "INT32_MIN", ("int64", -(2**63)): "INT64_MIN"}
"""The most negative integers, which have no literal of their own type (the magnitude overflows)."""

PLAIN_FLOATS = {d: (0.0, 0.5, -0.5, 1.0, -1.0, float(np.asarray(1 / 6, d))) for d in ("float32", "float64")}

_INT_SUFFIX = {"int32": "", "uint32": "u", "int64": "LL", "uint64": "ULL"}


def is_plain(x, dtype: str) -> bool:
    """Whether a constant stays a literal: 0 for integers; for floats 0, ±1, ±1/2 and 1/6 (the
    engine's own coefficients, used hundreds of times in a step: one table entry per use would
    crowd the L1 cache, measured 5 % slower) and tiny guards (|x| ≤ 1e-20)."""
    if dtype not in PLAIN_FLOATS:
        return x == 0
    return x in PLAIN_FLOATS[dtype] or abs(x) <= 1e-20


def float_literal(x: float, dtype: str) -> str:
    """The exact C literal of ``x`` as a ``float`` (``float32``) or ``double``: hex, NaN or ±inf."""
    s = "f" if dtype == "float32" else ""
    if math.isnan(x):
        return f"__builtin_nan{s}(\"\")"
    if math.isinf(x):
        return ("-" if x < 0 else "") + f"__builtin_inf{s}()"
    return float.hex(float(x)) + s


def int_literal(v: int, dtype: str) -> str:
    """The C literal of the integer ``v`` as the scalar type of ``dtype``."""
    return INT_MIN_NAMES.get((dtype, v), f"({SCALAR[dtype]})({v}{_INT_SUFFIX[dtype]})")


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
