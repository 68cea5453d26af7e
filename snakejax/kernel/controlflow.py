"""Lowering rules of control flow: inlined calls, ``cond`` and ``scan``.

A mixin of :class:`snakejax.kernel.codegen.Lowering` (it uses the lowering's ``lower``,
``emit``, ``let``, ``const`` and ``fresh``).

* ``jit``, ``closed_call``, ``custom_jvp_call``, ``custom_vjp_call`` and ``checkpoint`` are
  inlined (:data:`INLINE` names the parameter holding each one's jaxpr).
* ``cond`` with a per-candidate index runs each branch where some lane of the group takes it,
  then selects per lane.
* ``scan`` becomes a ``for`` loop over its carries; ``xs`` and stacked ``ys`` live in
  per-thread buffers of lane vectors (:class:`~snakejax.kernel.cxx.Stacked`).  The scan of
  length :data:`RUNTIME_LENGTH` loops the kernel's runtime ``n_steps`` times instead.
"""

from __future__ import annotations

import numpy as np

from .cxx import VEC, WIDTH, Stacked, UnsupportedPrimitive, Value

RUNTIME_LENGTH = 1_000_003
"""Sentinel scan length: a scan this long loops ``n_steps`` times, a runtime argument."""

INLINE = {"jit": "jaxpr", "pjit": "jaxpr", "closed_call": "call_jaxpr", "core_call": "call_jaxpr",
          "custom_jvp_call": "call_jaxpr", "custom_vjp_call": "call_jaxpr", "custom_vjp_call_jaxpr": "fun_jaxpr",
          "checkpoint": "jaxpr", "remat": "jaxpr", "remat2": "jaxpr", "custom_lin": None}
"""Call-like primitives inlined, each with the name of its jaxpr parameter (None: refused)."""


def _jaxpr(x):
    """(Jaxpr, consts) of a ClosedJaxpr or Jaxpr parameter."""
    if hasattr(x, "consts"):
        return x.jaxpr, list(x.consts)
    return x, []


class ControlFlowRules:
    """The call, ``cond`` and ``scan`` rules of :class:`~snakejax.kernel.codegen.Lowering`."""

    def inline(self, name, p, ins: list[Value]) -> list[Value]:
        """The outputs of the call-like primitive ``name`` (one of :data:`INLINE`), inlined."""
        key = INLINE[name]
        if key is None or key not in p:
            raise UnsupportedPrimitive(name)
        jaxpr, consts = _jaxpr(p[key])
        return self.lower(jaxpr, consts, ins)

    # -- cond ----------------------------------------------------------------------------------------------------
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

    # -- scan ----------------------------------------------------------------------------------------------------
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

