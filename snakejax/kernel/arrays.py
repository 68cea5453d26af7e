"""Lowering rules of the array primitives: everything but control flow and calls.

A mixin of :class:`snakejax.kernel.codegen.Lowering` (it uses the lowering's ``let``,
``const``, ``to_mask`` and ``mask_for``).  Each rule ``p_<primitive>(ins, params, out_avals)``
takes the operands as :class:`~snakejax.kernel.cxx.Value` tables and returns the results'.

* Elementwise primitives (arithmetic, comparisons, selects, conversions, bit operations,
  shifts) become one statement per element, operands broadcast to the output's shape.
  Semantics follow XLA's: ``max``/``min`` propagate NaN, float→int conversion truncates,
  ``rem`` is C's ``fmod``, ``integer_pow`` squares as XLA does.
* Shape primitives (slice, reshape, squeeze, stack, transpose, broadcast, pad, ...) emit
  nothing: they only rearrange the table of element names.
* Reductions and ``dot_general`` become sums (or max, min, ...) written out in index order.
"""

from __future__ import annotations

import math

import numpy as np

from .cxx import VEC, WIDTH, UnsupportedPrimitive, Value


class ArrayRules:
    """The elementwise, shape and reduction rules of :class:`~snakejax.kernel.codegen.Lowering`."""

    # -- helpers -------------------------------------------------------------------------------------------------
    def _need_float(self, name, ins):
        if ins[0].dtype not in ("float32", "float64"):
            raise UnsupportedPrimitive(f"{name} on {ins[0].dtype}")

    def elementwise(self, ins: list[Value], out_aval, fn) -> Value:
        """One statement per element of ``out_aval``: ``fn`` of the operands' element
        expressions (broadcast to its shape)."""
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
