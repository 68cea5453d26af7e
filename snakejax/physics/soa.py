"""Batch-last structure-of-arrays (SoA) engine: the reference physics, vectorised over candidates.

The reference step (:func:`snakejax.physics.integrator.step_with_depth`, ``method="semi_implicit"``)
is written for one worm with small 3×3/6×6 matrix products and is batched with ``vmap``;
XLA:CPU then executes hundreds of tiny batched dots per step and is overhead-bound.  This
module implements **the same equations** (forward kinematics, penalty contact with
``"anchor"`` or ``"velocity"`` friction, gravity, joint damping and limits, Featherstone's
articulated-body algorithm with a floating base, semi-implicit Euler with the exponential
map on the base orientation, blow-up freezing) on arrays whose **last** axis is the
candidate batch ``B``:

==============  ==================  ==================================================
field           shape               meaning (as :class:`snakejax.model.state.State`)
==============  ==================  ==================================================
``pos``         (3, B)              base COM, world (length)
``quat``        (4, B)              base orientation (w, x, y, z), body → world
``vel``         (6, B)              base ``[ω; v]`` in base coordinates (rad/s, length/s)
``q``, ``qd``   (nj, B)             hinge angles (rad) and rates (rad/s)
``anchor``      (3, nb, P, B)       friction anchors, world, **component first**
``time``        (B,)                simulated time (s)
==============  ==================  ==================================================

Every 3-vector and 3×3/6×6 matrix of the per-candidate algorithm is a Python list of
``(B,)`` (or ``(nb, P, B)``) arrays and every product is expanded by hand (the loops over
joints, rows and columns are Python loops that unroll at trace time).  There is no
``dot_general``, ``einsum`` or ``vmap`` in the step, so XLA fuses it into large elementwise
loops over ``B``, and every candidate's arithmetic is independent of its batch position
(bit-identical results for a candidate in any lane of any batch size).

**Constant folding.**  Leaves of the :class:`~snakejax.model.system.System` that are concrete when
traced (e.g. a system closed over by ``jit``) become Python floats, and products with
exact 0 and ±1 are dropped at trace time.  With the default spec every hinge turns about
+y, so the joint rotation has five non-zero entries and the motion subspace two; the
sparsity of the transforms, the diagonal segment inertia and the flat ground are all
exploited this way, while general ``joint_axes``, inertias and terrains still work (they
only cost more).  Traced leaves (a ``System`` passed as a ``jit`` argument, or one being
differentiated) are used as arrays, so gradients with respect to them are available.

Limitations, raised at the boundary: only ``method="semi_implicit"`` (no RK4); the system
is a single (unbatched) model whose scalar parameters are shared by the batch (``dt`` may
be a scalar or ``(B,)``).

Entry points: :func:`to_soa` / :func:`from_soa` (reference ``State`` batch ↔ SoA),
:func:`step` / :func:`step_with_depth`, :func:`simulate_soa` (array, function or
:class:`SoAPolicy` torques, with blow-up detection as :func:`snakejax.physics.integrator.simulate`)
:func:`jit` (``jax.jit`` with the fast-math XLA:CPU options this engine is tuned for) and
:func:`rollout_soa` (the march/pause objective of :func:`snakejax.task.objective.rollout`
for a batch of flat controllers, returning the same :class:`~snakejax.task.objective.Outcome`
with ``(B,)`` fields).
"""

from __future__ import annotations

import math
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from ..control.controller import ControllerLayout
from ..model.state import State
from ..model.system import System
from ..model.terrain import Plane
from ..task.objective import ObjectiveConfig, Outcome, score_outcome

_TINY = 1e-30  # as snakejax.physics.contact._TINY

# -------------------------------------------------------------------------------------------
# Trace-time scalar algebra.  A "scalar" is a Python float (a constant known at trace time)
# or an array broadcastable against (B,).  Products with exact 0 / ±1 are folded away.
# -------------------------------------------------------------------------------------------


def _is_const(x) -> bool:
    return isinstance(x, (int, float))


def _is0(x) -> bool:
    return _is_const(x) and x == 0


def _mul(a, b):
    if _is0(a) or _is0(b):
        return 0.0
    if _is_const(a):
        if a == 1:
            return b
        if a == -1:
            return -b
    if _is_const(b):
        if b == 1:
            return a
        if b == -1:
            return -a
    return a * b


def _add(a, b):
    if _is0(a):
        return b
    if _is0(b):
        return a
    return a + b


def _sub(a, b):
    if _is0(b):
        return a
    if _is0(a):
        return -b
    return a - b


def _sum(terms):
    out = 0.0
    for t in terms:
        out = _add(out, t)
    return out


def _dot(a, b):
    return _sum(_mul(x, y) for x, y in zip(a, b, strict=True))


def _scale(v, s):
    return [_mul(x, s) for x in v]


def _vadd(a, b):
    return [_add(x, y) for x, y in zip(a, b, strict=True)]


def _vsub(a, b):
    return [_sub(x, y) for x, y in zip(a, b, strict=True)]


def _cross(a, b):
    return [
        _sub(_mul(a[1], b[2]), _mul(a[2], b[1])),
        _sub(_mul(a[2], b[0]), _mul(a[0], b[2])),
        _sub(_mul(a[0], b[1]), _mul(a[1], b[0])),
    ]


def _T(M):
    return [list(r) for r in zip(*M, strict=True)]


def _matvec(M, v):
    return [_dot(row, v) for row in M]


def _matTvec(M, v):
    return [_dot([M[k][i] for k in range(len(M))], v) for i in range(len(M[0]))]


def _matmul(A, B):
    Bt = _T(B)
    return [[_dot(row, col) for col in Bt] for row in A]


def _sym(upper):
    """Full symmetric 3×3 from a function (i, j) -> entry evaluated for i <= j only."""
    M = [[None] * 3 for _ in range(3)]
    for i in range(3):
        for j in range(i, 3):
            M[i][j] = M[j][i] = upper(i, j)
    return M


def _skew(v):
    return [[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]]


def _neg(x):
    return -x if not _is0(x) else 0.0


def _bar(tree):
    """Materialise the array leaves of ``tree`` once, keeping trace-time constants.

    XLA:CPU fuses every elementwise producer into each of its consumers (there is no
    sibling multi-output fusion), so across the unrolled chain algorithms shared
    intermediates were recomputed once per consumer (sin/cos of the joint angles ~20× per
    step) and ``lax.optimization_barrier`` does not stop that on CPU.  A ``lax.cond`` does:
    its operands are materialised.  Both branches return the operands unchanged
    (``x + (x − x)`` is ``x`` for finite x and non-finite otherwise, so the predicate, any
    runtime bit, never changes a result and blow-ups stay detectable); the second branch
    only keeps XLA from removing the conditional.  Reverse mode transposes it into another
    ``cond``, so the backward pass is materialised at the same points.
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    idx = [i for i, x in enumerate(leaves) if not _is_const(x)]
    if not idx or not _BARRIERS:
        return tree
    uniq = {}
    for i in idx:  # a symmetric matrix holds the same array twice: pass it once
        uniq.setdefault(id(leaves[i]), leaves[i])
    arrs = list(uniq.values())
    pred = _never_magic(jnp.ravel(arrs[0])[0])
    out = jax.lax.cond(pred, lambda xs: xs, lambda xs: [x + (x - x) for x in xs], arrs)
    new = {k: x for k, x in zip(uniq, out, strict=True)}
    for i in idx:
        leaves[i] = new[id(leaves[i])]
    return jax.tree_util.tree_unflatten(treedef, leaves)


_BARRIERS = True


def _never_magic(x):
    """A predicate XLA cannot fold that is true for every value but one NaN bit pattern.

    The identity branch of :func:`_bar` then runs (a branch costs one thunk per array when
    taken, so the predicate must not depend on the sign of the data); both branches are
    correct for any value, so the exception changes nothing.
    """
    if x.dtype == jnp.float64:
        bits, magic = jax.lax.bitcast_convert_type(x, jnp.int64), 0x7FF5A5A5A5A5A5A5
    elif x.dtype == jnp.float32:
        bits, magic = jax.lax.bitcast_convert_type(x, jnp.int32), 0x7FA5A5A5
    else:
        return jnp.asarray(x, jnp.float32) != jnp.float32(0.123456789)
    return bits != jnp.asarray(magic, bits.dtype)


# -------------------------------------------------------------------------------------------
# Compiling SoA programs.
# -------------------------------------------------------------------------------------------

FAST_MATH_OPTIONS = {
    "xla_cpu_enable_fast_math": True,
    "xla_cpu_fast_math_honor_nans": True,
    "xla_cpu_fast_math_honor_infs": True,
}
"""XLA:CPU options :func:`jit` compiles with by default.

LLVM fast-math (reassociation, contraction, reciprocal multiplication, library-free
transcendental approximations) with NaN and infinity semantics kept, so blow-ups are still
detected.  On this engine it also lets XLA drop the copies that each :func:`_bar`
conditional otherwise makes of its operands (copies and conditionals were 29 % of kernel
time at B = 4096, ``experiments/profile_step.py --plain``): the SoA step runs 1.2–1.7×
faster (``experiments/benchmark.py`` measures both).  Results stay
within float rounding of the reference (``tests/test_soa.py`` checks float64 agreement);
every op is still per candidate, so lanes and batch sizes do not change a candidate's bits.
"""


FAST_MATH_LANES = 64
"""Batch multiple that keeps fast-math programs lane-independent.  XLA:CPU runs each
elementwise loop as an unrolled AVX-512 body plus a remainder loop; without fast math both
round alike, with it (contraction, reassociation) they need not: in a 16-candidate chunk
lanes 8–15 then diverge over a chaotic horizon.  With the batch a multiple of 64 every lane
runs the loop body (``tests/test_evaluate.py`` checks lanes of 64- and 256-wide chunks)."""


def fast_math_safe(batch: int, n_devices: int = 1) -> bool:
    """Whether ``batch`` split evenly over ``n_devices`` keeps every lane of every device in
    the vectorised loop body (see above)."""
    batch, n_devices = int(batch), int(n_devices)
    return batch % n_devices == 0 and (batch // n_devices) % FAST_MATH_LANES == 0


def jit(fn: Callable, *, fast_math: bool = True, **jit_kwargs) -> Callable:
    """``jax.jit(fn, **jit_kwargs)`` with :data:`FAST_MATH_OPTIONS` on CPU (``fast_math=False``: plain).

    Use ``fast_math=fast_math_safe(B, n_devices)`` where bit-identical lanes matter and the
    batch B per device may not be a multiple of :data:`FAST_MATH_LANES`.
    """
    if fast_math and jax.default_backend() == "cpu":
        opts = dict(jit_kwargs.pop("compiler_options", None) or {})
        jit_kwargs["compiler_options"] = {**FAST_MATH_OPTIONS, **opts}
    return jax.jit(fn, **jit_kwargs)


# -------------------------------------------------------------------------------------------
# The batch-last state.
# -------------------------------------------------------------------------------------------


class SoAState(eqx.Module):
    """A batch of worm states, candidate axis last (see the module table for shapes/units)."""

    pos: Float[Array, "3 B"]
    quat: Float[Array, "4 B"]
    vel: Float[Array, "6 B"]
    q: Float[Array, "nj B"]
    qd: Float[Array, "nj B"]
    anchor: Float[Array, "3 nb P B"]
    time: Float[Array, " B"]

    @property
    def batch(self) -> int:
        return self.time.shape[-1]


def to_soa(states: State) -> SoAState:
    """Batched reference states (every leaf with a leading batch axis B) → :class:`SoAState`.

    A single unbatched ``State`` (``pos.shape == (3,)``) becomes a batch of one.
    """
    if not isinstance(states, State):
        raise TypeError(f"to_soa expects a snakejax State, got {type(states).__name__}")
    if jnp.ndim(states.pos) == 1:
        states = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], states)
    B = jnp.shape(states.time)[0] if jnp.ndim(states.time) == 1 else None
    if B is None or jnp.shape(states.pos) != (B, 3) or jnp.ndim(states.anchor) != 4:
        raise ValueError(
            "to_soa expects a State batch with leaves of shape (B, ...): pos (B, 3), time (B,), "
            f"anchor (B, nb, P, 3); got pos {jnp.shape(states.pos)}, time {jnp.shape(states.time)}, "
            f"anchor {jnp.shape(states.anchor)}"
        )
    mv = lambda x: jnp.moveaxis(jnp.asarray(x), 0, -1)  # noqa: E731
    return SoAState(
        pos=mv(states.pos),
        quat=mv(states.quat),
        vel=mv(states.vel),
        q=mv(states.q),
        qd=mv(states.qd),
        anchor=jnp.transpose(jnp.asarray(states.anchor), (3, 1, 2, 0)),
        time=jnp.asarray(states.time),
    )


def from_soa(state: SoAState) -> State:
    """:class:`SoAState` → reference ``State`` batch (leading batch axis), the inverse of :func:`to_soa`.

    Extra leading axes (e.g. recorded steps ``(T, ..., B)``) stay in front of the batch axis.
    """
    lead = jnp.ndim(state.time) - 1
    mv = lambda x: jnp.moveaxis(x, -1, lead)  # noqa: E731
    anchor = jnp.moveaxis(state.anchor, (lead, lead + 1, lead + 2, lead + 3), (lead + 3, lead + 1, lead + 2, lead))
    return State(
        pos=mv(state.pos), quat=mv(state.quat), vel=mv(state.vel), q=mv(state.q), qd=mv(state.qd),
        anchor=anchor, time=state.time,
    )


def broadcast_soa(state: State, batch: int) -> SoAState:
    """One reference ``State`` repeated in ``batch`` lanes."""
    if not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ValueError(f"batch must be a positive integer, got {batch!r}")
    return to_soa(jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch,) + jnp.shape(x)), state))


def check_soa_state(system: System, state: SoAState) -> int:
    """Raise ``ValueError`` naming the field if ``state`` has the wrong shape for ``system``; return B."""
    if not isinstance(state, SoAState):
        raise TypeError(f"expected an SoAState (see snakejax.physics.soa.to_soa), got {type(state).__name__}")
    spec = system.spec
    nb, nj, P = spec.n_segments, spec.n_joints, system.contact_points.shape[0]
    if jnp.ndim(state.time) != 1:
        raise ValueError(f"SoAState.time must have shape (B,), got {jnp.shape(state.time)}")
    B = jnp.shape(state.time)[0]
    shapes = dict(pos=(3, B), quat=(4, B), vel=(6, B), q=(nj, B), qd=(nj, B), anchor=(3, nb, P, B))
    for name, shape in shapes.items():
        if jnp.shape(getattr(state, name)) != shape:
            raise ValueError(
                f"SoAState.{name} must have shape {shape} for this worm and batch B={B} (batch last), "
                f"got {jnp.shape(getattr(state, name))}"
            )
    return B


# -------------------------------------------------------------------------------------------
# The model, read at trace time.
# -------------------------------------------------------------------------------------------


def _leaf(x):
    """Concrete leaf -> nested Python floats (foldable); traced leaf -> the array itself."""
    if isinstance(x, jax.core.Tracer):
        return x
    a = np.asarray(x, dtype=float)
    return a.tolist() if a.ndim else float(a)


def _vec_leaf(x, dtype, shape):
    """Leaf used in vectorised (array) form, e.g. per-joint limits as (nj, 1)."""
    if isinstance(x, jax.core.Tracer):
        return jnp.reshape(x, shape)
    return np.asarray(x, dtype=dtype).reshape(shape)


class _Geo:
    """The system's leaves, as trace-time scalars (see :func:`_leaf`)."""

    def __init__(self, system: System):
        spec = system.spec
        f = system.dtype
        self.dtype = f
        self.nb, self.nj, self.P = spec.n_segments, spec.n_joints, int(system.contact_points.shape[0])
        self.mass = _leaf(system.mass)
        self.inertia = _leaf(system.inertia)
        self.axis = _leaf(system.joint_axis)
        self.rp = _leaf(system.joint_parent_point)
        self.rc = _leaf(system.joint_child_point)
        nj = self.nj
        self.joint_damping = _vec_leaf(system.joint_damping, f, (nj, 1))
        self.joint_lower = _vec_leaf(system.joint_lower, f, (nj, 1))
        self.joint_upper = _vec_leaf(system.joint_upper, f, (nj, 1))
        self.limit_k = _leaf(system.limit_stiffness)
        self.limit_c = _leaf(system.limit_damping)
        cp = _vec_leaf(system.contact_points, f, (self.P, 3))
        self.cpts = [cp[:, k].reshape(1, self.P, 1) for k in range(3)]  # (1, P, 1) each
        self.gravity = _leaf(system.gravity)
        c = system.contact
        self.friction_model = c.friction_model
        self.k, self.c, self.mu = _leaf(c.stiffness), _leaf(c.damping), _leaf(c.friction)
        self.kt, self.ct, self.eps = _leaf(c.tangential_stiffness), _leaf(c.tangential_damping), _leaf(c.velocity_eps)
        self.terrain = system.terrain
        if isinstance(system.terrain, Plane):
            s = _leaf(system.terrain.slope)
            self.slope = s
            if _is_const(s):
                inv = 1.0 / math.sqrt(1.0 + s * s)
                self.plane_normal = [-s * inv, 0.0, inv]
            else:
                inv = 1.0 / jnp.sqrt(1.0 + s * s)
                self.plane_normal = [-s * inv, 0.0, inv]
        else:
            self.slope = None
            self.plane_normal = None
        self.blowup_speed = _leaf(system.blowup_speed)
        self.muscle_map = _leaf(system.muscle_map)

    def ground(self, x, y):
        """Height (like x) and unit normal (3 scalars) of the terrain at points (x, y)."""
        if self.plane_normal is not None:
            return _mul(self.slope, x), self.plane_normal
        shape = jnp.shape(x)
        xf, yf = jnp.ravel(x), jnp.ravel(y)
        h = jax.vmap(self.terrain.height)(xf, yf).reshape(shape)
        n = jax.vmap(self.terrain.normal)(xf, yf)
        return h, [n[:, k].reshape(shape) for k in range(3)]


def _rows(x, n_lead: int):
    """The ``(..., B)`` array ``x`` as a list of its rows over the first ``n_lead`` axes."""
    shape = jnp.shape(x)
    lead = int(np.prod(shape[:n_lead]))
    flat = jnp.reshape(x, (lead,) + tuple(shape[n_lead:]))
    return [flat[i] for i in range(lead)]


def _tree(op, xs):
    """Pairwise ``op``-reduction of a list of arrays (a balanced tree of elementwise ops)."""
    xs = list(xs)
    while len(xs) > 1:
        xs = [op(xs[i], xs[i + 1]) if i + 1 < len(xs) else xs[i] for i in range(0, len(xs), 2)]
    return xs[0]


def _lead_reduce(op, x, axes):
    """``op``-reduce ``x`` over the leading ``axes`` (a tuple ``(0, ..., k-1)`` or ``(1,)`` etc.).

    XLA:CPU emits a reduction over non-minor axes as a strided, unvectorised loop (the
    blow-up check over the (3, nb, P, B) anchors alone took 1.3 ms of an 8 ms step at
    B = 4096).  Summing contiguous row slices instead is one vectorised elementwise fusion.
    """
    axes = tuple(sorted(a % jnp.ndim(x) for a in axes))
    k = len(axes)
    if axes != tuple(range(axes[0], axes[0] + k)) or axes[-1] >= jnp.ndim(x) - 1:
        raise ValueError(f"_lead_reduce needs contiguous non-batch axes, got {axes} for shape {jnp.shape(x)}")
    x = jnp.moveaxis(x, axes, tuple(range(k))) if axes[0] else x
    return _tree(op, _rows(x, k))


def _stack(xs, like):
    """Stack per-body scalars (arrays or constants) into one (n, ...) array."""
    return jnp.stack([jnp.broadcast_to(jnp.asarray(x, like.dtype), like.shape) for x in xs])


# -------------------------------------------------------------------------------------------
# Kinematics, contact, dynamics (one step of the reference model, batch last).
# -------------------------------------------------------------------------------------------


def _quat_matrix(w, x, y, z):
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


class _Kin:
    """Per-body kinematics as lists of (B,) scalars plus stacked (nb, B) copies.

    R[i]: 3×3 body→world; p[i]: world COM; v[i]: body-frame ``[ω; v]``; E[j], o[j]: child
    rotation and origin in parent coordinates; S[j]: motion subspace (child frame).
    """

    def __init__(self, geo: _Geo, state: SoAState):
        quat, pos, vel = state.quat, state.pos, state.vel
        R = [_quat_matrix(quat[0], quat[1], quat[2], quat[3])]
        p = [[pos[0], pos[1], pos[2]]]
        v = [[vel[i] for i in range(6)]]
        cq, sq = _bar((jnp.cos(state.q), jnp.sin(state.q)))
        E_, o_, S_ = [], [], []
        eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        for j in range(geo.nj):
            u, rp, rc = geo.axis[j], geo.rp[j], geo.rc[j]
            k = _skew(u)
            kk = _matmul(k, k)
            s, omc = sq[j], 1.0 - cq[j]
            E = [[_add(_add(eye[a][b], _mul(s, k[a][b])), _mul(omc, kk[a][b])) for b in range(3)] for a in range(3)]
            o = _vsub(rp, _matvec(E, rc))
            S = [u[0], u[1], u[2]] + _cross(rc, u)
            Rp, pp, vp = R[-1], p[-1], v[-1]
            w_, l_ = vp[:3], vp[3:]
            vw = _matTvec(E, w_)
            vl = _matTvec(E, _vsub(l_, _cross(o, w_)))
            Rc, pc, vc = _bar((_matmul(Rp, E), _vadd(pp, _matvec(Rp, o)), _vadd(vw + vl, _scale(S, state.qd[j]))))
            R.append(Rc)
            p.append(pc)
            v.append(vc)
            E_.append(E)
            o_.append(o)
            S_.append(S)
        self.R, self.p, self.v, self.E, self.o, self.S = R, p, v, E_, o_, S_
        like = state.time
        self.Rst = [[_stack([Ri[a][b] for Ri in R], like) for b in range(3)] for a in range(3)]
        self.pst = [_stack([pi[a] for pi in p], like) for a in range(3)]
        self.vst = [_stack([vi[a] for vi in v], like) for a in range(6)]
        self.Rst, self.pst, self.vst = _bar((self.Rst, self.pst, self.vst))


def _contact(geo: _Geo, kin: _Kin, anchor):
    """Penalty ground reaction (as :func:`snakejax.physics.contact.contact_forces`) plus gravity.

    Returns ``(f_ext, new_anchor, depth)``: body-frame wrenches about each COM, six (nb, B)
    arrays ``[n; f]`` (contact + weight); anchors (3, nb, P, B); deepest penetration (B,).
    """
    Rst, pst = kin.Rst, kin.pst
    e = lambda x: x[:, None, :]  # (nb, B) -> (nb, 1, B)  # noqa: E731
    r = geo.cpts
    # Offsets of the points from the COM in world axes, d = R r, and world velocities.
    d = [_sum(_mul(e(Rst[a][b]), r[b]) for b in range(3)) for a in range(3)]
    pw = [e(pst[a]) + d[a] for a in range(3)]
    w_b, v_b = kin.vst[:3], kin.vst[3:]
    w_w = [_dot(Rst[a], w_b) for a in range(3)]  # (nb, B)
    v_w = [_dot(Rst[a], v_b) for a in range(3)]
    wxd = _cross([e(x) for x in w_w], d)
    vw = [e(v_w[a]) + wxd[a] for a in range(3)]
    # d, pw, vw are not materialised: recomputing them in each consumer (a dozen flops per
    # point) is cheaper than writing and re-reading nine (nb, P, B) arrays (measured 1.25×).
    h, n = geo.ground(pw[0], pw[1])
    depth = _mul(_sub(h, pw[2]), n[2])
    touching = depth > 0
    vn = _dot(vw, n)
    fn = jnp.where(touching, jnp.maximum(_sub(_mul(geo.k, depth), _mul(geo.c, vn)), 0.0), 0.0)
    vt = [_sub(vw[a], _mul(vn, n[a])) for a in range(3)]
    fmax = _mul(geo.mu, fn)
    if geo.friction_model == "anchor":
        delta = [pw[a] - anchor[a] for a in range(3)]
        dn = _dot(delta, n)
        delta_t = [_sub(delta[a], _mul(dn, n[a])) for a in range(3)]
        trial = [_sub(_mul(-geo.kt if _is_const(geo.kt) else -geo.kt, delta_t[a]), _mul(geo.ct, vt[a])) for a in range(3)]
        norm = jnp.sqrt(_dot(trial, trial) + _TINY)
        slipping = norm > fmax
        scale = jnp.where(slipping, fmax / norm, 1.0)
        ft = [_mul(trial[a], scale) for a in range(3)]
        kt = max(geo.kt, _TINY) if _is_const(geo.kt) else jnp.maximum(geo.kt, _TINY)
        inv_kt = 1.0 / kt if _is_const(kt) else 1.0 / kt
        new_anchor = jnp.stack(
            [jnp.where(touching, jnp.where(slipping, pw[a] + _mul(ft[a], inv_kt), anchor[a]), pw[a]) for a in range(3)]
        )
    else:
        g = -fmax * jax.lax.rsqrt(_dot(vt, vt) + _mul(geo.eps, geo.eps))
        ft = [_mul(g, vt[a]) for a in range(3)]
        new_anchor = jnp.stack([jnp.broadcast_to(x, fn.shape) for x in pw])
    F = [_add(_mul(fn, n[a]), ft[a]) for a in range(3)]  # (nb, P, B) world
    F, new_anchor, depth = _bar((F, new_anchor, depth))
    Fsum = [_lead_reduce(jnp.add, x, (1,)) for x in F]
    Msum = [_lead_reduce(jnp.add, x, (1,)) for x in _cross(d, F)]
    # Body frame: f = Rᵀ (Σ F + m g), n = Rᵀ Σ d × F.
    m = geo.mass
    mcol = np.asarray(m, geo.dtype).reshape(-1, 1) if not isinstance(m, jax.Array) else m[:, None]
    Fg = [_add(Fsum[a], _mul(mcol, geo.gravity[a])) for a in range(3)]
    f_lin = [_dot([Rst[b][a] for b in range(3)], Fg) for a in range(3)]
    f_ang = [_dot([Rst[b][a] for b in range(3)], Msum) for a in range(3)]
    depth_max = jnp.maximum(_lead_reduce(jnp.maximum, depth, (0, 1)), 0.0)
    return _bar(f_ang + f_lin), new_anchor, depth_max


def _passive(geo: _Geo, q, qd):
    """Joint damping + limit penalty (as :func:`snakejax.physics.dynamics.passive_torques`), (nj, B)."""
    over = jnp.maximum(q - geo.joint_upper, 0.0)
    under = jnp.maximum(geo.joint_lower - q, 0.0)
    beyond = (over > 0) | (under > 0)
    limit = _mul(-geo.limit_k if _is_const(geo.limit_k) else -geo.limit_k, over - under) - jnp.where(
        beyond, _mul(geo.limit_c, qd), 0.0
    )
    return limit - geo.joint_damping * qd


def _aba(geo: _Geo, kin: _Kin, qd, tau, f_ext):
    """Articulated-body algorithm (as :func:`snakejax.physics.dynamics.forward_dynamics`), expanded.

    Spatial inertias are kept as 3×3 blocks ``[[A, Bm], [Bmᵀ, C]]``; the transform of an
    articulated inertia to the parent, ``Xᵀ Ia X`` with ``X = [[Eᵀ, 0], [−Eᵀ o×, Eᵀ]]``, is
    ``A' = E A Eᵀ`` etc. followed by the shift ``A'' = A' − M − Mᵀ − o× C' o×`` (``M = B' o×``),
    ``B'' = B' + o× C'``, ``C'' = C'``.  The 6×6 base solve is an unrolled LDLᵀ.

    Returns ``(a0, qdd)``: six (B,) base accelerations and a list of nj (B,) hinge accelerations.
    """
    nb, nj = geo.nb, geo.nj
    A, Bm, C, pA = [], [], [], []
    for i in range(nb):
        Ic = geo.inertia[i]
        m = geo.mass[i]
        Ic = [[Ic[a][b] for b in range(3)] for a in range(3)]
        w, vl = kin.v[i][:3], kin.v[i][3:]
        hw = _matvec(Ic, w)
        hv = _scale(vl, m)
        # crf(v) (I v) = [w × hw + vl × (m vl); w × (m vl)]; vl × (m vl) is exactly zero.
        n_ = _cross(w, hw)
        f_ = _cross(w, hv)
        fe = [f_ext[a][i] for a in range(6)]
        pA.append(_vsub(n_ + f_, fe))
        A.append(Ic)
        Bm.append([[0.0] * 3 for _ in range(3)])
        C.append([[m if a == b else 0.0 for b in range(3)] for a in range(3)])
    cs, Us, invDs, us = [None] * nj, [None] * nj, [None] * nj, [None] * nj
    for j in range(nj):
        S, w, vl = kin.S[j], kin.v[j + 1][:3], kin.v[j + 1][3:]
        mw, mv = _scale(S[:3], qd[j]), _scale(S[3:], qd[j])
        cs[j] = _cross(w, mw) + _vadd(_cross(w, mv), _cross(vl, mw))
    # cs and the rigid-body pA have tiny cones: fusing them into their consumers is cheaper than materialising.
    for j in reversed(range(nj)):
        i, S, E, o = j + 1, kin.S[j], kin.E[j], kin.o[j]
        Sw, Sv = S[:3], S[3:]
        Ai, Bi, Ci = A[i], Bm[i], C[i]
        Uw = _vadd(_matvec(Ai, Sw), _matvec(Bi, Sv))
        Uv = _vadd(_matTvec(Bi, Sw), _matvec(Ci, Sv))
        U = Uw + Uv
        D = _dot(S, U)
        invD = 1.0 / D
        u = tau[j] - _dot(S, pA[i])
        U, invD, u = _bar((U, invD, u))
        Us[j], invDs[j], us[j] = U, invD, u
        Us_ = _scale(U, invD)
        Ia_A = _sym(lambda a, b: _sub(Ai[a][b], _mul(Us_[a], Uw[b])))  # noqa: B023 (evaluated at once)
        Ia_B = [[_sub(Bi[a][b], _mul(Us_[a], Uv[b])) for b in range(3)] for a in range(3)]
        Ia_C = _sym(lambda a, b: _sub(Ci[a][b], _mul(Us_[3 + a], Uv[b])))  # noqa: B023 (evaluated at once)
        c = cs[j]
        Iac_w = _vadd(_matvec(Ia_A, c[:3]), _matvec(Ia_B, c[3:]))
        Iac_v = _vadd(_matTvec(Ia_B, c[:3]), _matvec(Ia_C, c[3:]))
        uD = _mul(u, invD)
        pa = _vadd(_vadd(pA[i], Iac_w + Iac_v), _scale(U, uD))
        # Xᵀ Ia X.
        ET = _T(E)
        TA, TC = _matmul(Ia_A, ET), _matmul(Ia_C, ET)
        A1 = _sym(lambda a, b: _dot(E[a], [TA[k][b] for k in range(3)]))  # noqa: B023
        B1 = _matmul(E, _matmul(Ia_B, ET))
        C1 = _sym(lambda a, b: _dot(E[a], [TC[k][b] for k in range(3)]))  # noqa: B023
        ox = _skew(o)
        M = _matmul(B1, ox)
        oxC = _matmul(ox, C1)
        # −o× C' o× = o×ᵀ C' o× (symmetric).
        A2 = _sym(lambda a, b: _sub(_sub(_sub(A1[a][b], M[a][b]), M[b][a]), _dot(oxC[a], [ox[k][b] for k in range(3)])))  # noqa: B023 (evaluated at once)
        B2 = [[_add(B1[a][b], oxC[a][b]) for b in range(3)] for a in range(3)]
        A[j] = _sym(lambda a, b: _add(A[j][a][b], A2[a][b]))  # noqa: B023 (evaluated at once)
        Bm[j] = [[_add(Bm[j][a][b], B2[a][b]) for b in range(3)] for a in range(3)]
        C[j] = _sym(lambda a, b: _add(C[j][a][b], C1[a][b]))  # noqa: B023 (evaluated at once)
        # Xᵀ pa = [E n + o × (E f); E f].
        Ef = _matvec(E, pa[3:])
        pA[j] = _vadd(pA[j], _vadd(_matvec(E, pa[:3]), _cross(o, Ef)) + Ef)
        A[j], Bm[j], C[j], pA[j] = _bar((A[j], Bm[j], C[j], pA[j]))
    M6 = [A[0][a] + Bm[0][a] for a in range(3)] + [[Bm[0][b][a] for b in range(3)] + C[0][a] for a in range(3)]
    a0 = _bar([-x for x in _ldl_solve(M6, pA[0])])
    a, qdd = a0, []
    for j in range(nj):
        E, o, S = kin.E[j], kin.o[j], kin.S[j]
        aw = _matTvec(E, a[:3])
        av = _matTvec(E, _vsub(a[3:], _cross(o, a[:3])))
        ap = _vadd(aw + av, cs[j])
        qj = _mul(_sub(us[j], _dot(Us[j], ap)), invDs[j])
        a, qj = _bar((_vadd(ap, _scale(S, qj)), qj))
        qdd.append(qj)
    return a0, qdd


def _ldl_solve(M, b):
    """Solve ``M x = b`` for a symmetric positive-definite 6×6 M by an unrolled LDLᵀ."""
    n = len(b)
    L = [[None] * n for _ in range(n)]
    invD = [None] * n
    D = [None] * n
    for j in range(n):
        d = _sub(M[j][j], _sum(_mul(_mul(L[j][k], L[j][k]), D[k]) for k in range(j)))
        D[j] = d
        invD[j] = 1.0 / d
        for i in range(j + 1, n):
            L[i][j] = _mul(_sub(M[i][j], _sum(_mul(_mul(L[i][k], L[j][k]), D[k]) for k in range(j))), invD[j])
    y = [None] * n
    for i in range(n):
        y[i] = _sub(b[i], _sum(_mul(L[i][k], y[k]) for k in range(i)))
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = _sub(_mul(y[i], invD[i]), _sum(_mul(L[k][i], x[k]) for k in range(i + 1, n)))
    return x


def _quat_mul(a, b):
    aw, av = a[0], a[1:]
    bw, bv = b[0], b[1:]
    w = aw * bw - _dot(av, bv)
    v = _vadd(_vadd(_scale(bv, aw), _scale(av, bw)), _cross(av, bv))
    return [w] + v


def _quat_exp(phi):
    th2 = _dot(phi, phi)
    small = th2 < 1e-12
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    half = 0.5 * th
    s = jnp.where(small, 0.5 - th2 / 48.0, jnp.sin(half) / th)
    c = jnp.where(small, 1.0 - th2 / 8.0, jnp.cos(half))
    return [c] + _scale(phi, s)


def _step_kin(geo: _Geo, state: SoAState, kin: _Kin, tau, dt):
    """One semi-implicit Euler step given the kinematics of ``state``; returns (new, depth)."""
    f_ext, new_anchor, depth = _contact(geo, kin, state.anchor)
    tau_total = tau + _passive(geo, state.q, state.qd)
    qd_rows = [state.qd[j] for j in range(geo.nj)]
    tau_rows = [tau_total[j] for j in range(geo.nj)]
    a0, qdd = _aba(geo, kin, qd_rows, tau_rows, f_ext)
    R0 = kin.R[0]
    w, v = [state.vel[i] for i in range(3)], [state.vel[i] for i in range(3, 6)]
    w_new = [w[a] + dt * a0[a] for a in range(3)]
    wxv = _cross(w, v)
    w_world = _matvec(R0, w_new)
    v_world = _matvec(R0, [v[a] + dt * (a0[3 + a] + wxv[a]) for a in range(3)])
    qd = state.qd + dt * jnp.stack(qdd)
    pos = state.pos + dt * jnp.stack(v_world)
    # Reference: quat ⊗ exp(dt · R0ᵀ w_world), and R0ᵀ w_world = w_new.
    quat = _quat_mul([state.quat[i] for i in range(4)], _quat_exp([dt * x for x in _matTvec(R0, w_world)]))
    inv = 1.0 / jnp.sqrt(_dot(quat, quat))
    quat = [x * inv for x in quat]
    R1 = _quat_matrix(*quat)
    vel = _matTvec(R1, w_world) + _matTvec(R1, v_world)
    new = SoAState(
        pos=pos,
        quat=jnp.stack(quat),
        vel=jnp.stack(vel),
        q=state.q + dt * qd,
        qd=qd,
        anchor=new_anchor,
        time=state.time + dt,
    )
    return new, depth


def _check_method(method):
    if method != "semi_implicit":
        raise NotImplementedError(
            f"snakejax.soa implements only method='semi_implicit' (got {method!r}); use snakejax.simulate for rk4"
        )


def _as_dt(dt, f, B):
    if not isinstance(dt, jax.core.Tracer):
        d = np.asarray(dt)
        if d.shape not in ((), (B,)):
            raise ValueError(f"dt must be a scalar or have shape (B,) = ({B},), got {d.shape}")
        if not np.all(np.isfinite(d)) or np.any(d <= 0):
            raise ValueError(f"dt must be positive and finite, got {dt!r}")
    elif jnp.shape(dt) not in ((), (B,)):
        raise ValueError(f"dt must be a scalar or have shape (B,) = ({B},), got {jnp.shape(dt)}")
    return jnp.asarray(dt, f)


def step_with_depth(
    system: System, state: SoAState, tau: Float[Array, "nj B"], dt, method: str = "semi_implicit"
) -> tuple[SoAState, Float[Array, " B"]]:
    """:func:`step`, also returning each candidate's deepest penetration at the start state (B,)."""
    _check_method(method)
    B = check_soa_state(system, state)
    nj = system.spec.n_joints
    if jnp.shape(tau) != (nj, B):
        raise ValueError(f"tau must have shape (n_joints, B) = ({nj}, {B}) (batch last), got {jnp.shape(tau)}")
    geo = _Geo(system)
    dt = _as_dt(dt, system.dtype, B)
    kin = _Kin(geo, state)
    return _step_kin(geo, state, kin, jnp.asarray(tau, system.dtype), dt)


def step(system: System, state: SoAState, tau: Float[Array, "nj B"], dt, method: str = "semi_implicit") -> SoAState:
    """Advance every candidate one semi-implicit Euler step of ``dt`` (s) under hinge torques
    ``tau`` (nj, B): the reference :func:`snakejax.physics.integrator.step`, batch last."""
    return step_with_depth(system, state, tau, dt, method)[0]


# -------------------------------------------------------------------------------------------
# Rollouts.
# -------------------------------------------------------------------------------------------


class SoAPolicy(eqx.Module):
    """Batch-last torque program: ``tau (nj, B), carry = policy(t (B,), state, carry)``."""

    def init(self, state: SoAState):
        return jnp.zeros((), jnp.int32)

    def __call__(self, t, state: SoAState, carry):
        raise NotImplementedError


class _TorqueArray(SoAPolicy):
    torques: Float[Array, "n nj B"]

    def __call__(self, t, state, carry):
        return self.torques[carry], carry + 1


class _TimeFunction(SoAPolicy):
    fn: Callable = eqx.field(static=True)

    def __call__(self, t, state, carry):
        return self.fn(t), carry


class SoATrajectory(eqx.Module):
    """Result of :func:`simulate_soa` (as :class:`snakejax.physics.integrator.Trajectory`, batch last).

    Attributes:
        states: SoA states every ``stride`` steps, leaves (n_steps // stride, ..., B).
        final: last state (frozen at the last good state per candidate that blew up).
        blew_up: (B,) bool.  blowup_time: (B,) time of the first bad step (inf if none).
        max_depth: (B,) deepest penetration.  carry: the policy's final carry.
    """

    states: SoAState
    final: SoAState
    blew_up: Bool[Array, " B"]
    blowup_time: Float[Array, " B"]
    max_depth: Float[Array, " B"]
    carry: object


def _is_ok(geo: _Geo, s: SoAState) -> Bool[Array, " B"]:
    """Finite generalized state and speeds below ``blowup_speed``, per candidate (B,).

    The friction anchors are not scanned: a new anchor is the contact point (finite when
    the previous state was) plus the tangential force over ``kt``, and that force enters the
    body wrenches, so a non-finite anchor makes the velocities of the same step non-finite.
    The verdict is therefore the reference's (which scans every leaf) at 1/40 of the cost.
    """
    finite = None
    for x in (s.pos, s.quat, s.vel, s.q, s.qd):
        fx = jnp.isfinite(_tree(jnp.add, [r * 0 for r in _rows(x, 1)]))  # x·0 = 0 iff x finite
        finite = fx if finite is None else finite & fx
    speed = _tree(jnp.maximum, [jnp.abs(r) for r in _rows(s.vel, 1) + _rows(s.qd, 1)])
    return finite & jnp.isfinite(s.time) & (speed < geo.blowup_speed)


def _scan(geo, state, policy_fn, carry0, dt, n_steps, stride, remat, unroll):
    """The step loop of :func:`snakejax.physics.integrator.simulate`; ``policy_fn(t, s, kin, pc)``."""
    f = geo.dtype
    B = state.batch

    t0 = state.time

    def one(carry, _):
        s, pc, bad, t_bad, depth, k = carry
        kin = _Kin(geo, s)
        tau, pc_new = policy_fn(s.time, s, kin, pc)
        new, d = _step_kin(geo, s, kin, jnp.asarray(tau, f), dt)
        # The clock is t0 + k·dt from a step counter, as in snakejax.physics.integrator.simulate.
        k = k + 1
        new = eqx.tree_at(lambda x: x.time, new, t0 + k.astype(f) * dt)
        # Materialised once: XLA would otherwise fuse the whole check into every select below.
        ok = _bar((_is_ok(geo, new) & ~bad).astype(f)) > 0.5
        s = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, s)
        t_bad = jnp.where(bad | ok, t_bad, new.time)
        depth = jnp.where(bad, depth, jnp.maximum(depth, d))
        return (s, pc_new, bad | ~ok, t_bad, depth, k), None

    def block(carry, _):
        carry, _ = jax.lax.scan(one, carry, None, length=stride, unroll=unroll)
        return carry, carry[0]

    if remat:
        block = jax.checkpoint(block)
    init = (state, carry0, jnp.zeros(B, bool), jnp.full(B, jnp.inf, f), jnp.zeros(B, f), jnp.zeros((), jnp.int32))
    (s, pc, bad, t_bad, depth, _), states = jax.lax.scan(block, init, None, length=n_steps // stride)
    return (s, pc, bad, t_bad, depth), states


def _check_steps(n_steps, stride):
    if not isinstance(n_steps, (int, np.integer)) or n_steps <= 0:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    if not isinstance(stride, (int, np.integer)) or stride <= 0 or n_steps % stride:
        raise ValueError(f"stride must be a positive integer dividing n_steps={n_steps}, got {stride!r}")


def simulate_soa(
    system: System,
    state: SoAState | State,
    program,
    dt,
    n_steps: int,
    stride: int | None = None,
    remat: bool = False,
    unroll: int = 1,
    method: str = "semi_implicit",
) -> SoATrajectory:
    """Integrate a batch for ``n_steps`` steps (the reference :func:`snakejax.simulate`, batch last).

    Args:
        system: the model (shared by all candidates).
        state: an :class:`SoAState`, or a reference ``State`` batch (converted by :func:`to_soa`).
        program: hinge torques: an array (n_steps, nj, B); a function ``t (B,) ↦ (nj, B)``;
            or an :class:`SoAPolicy`.
        dt: step (s), scalar or (B,).
        n_steps: number of steps (static).  stride: record every ``stride`` steps (default:
            only the final state).  remat: ``jax.checkpoint`` each block of ``stride`` steps
            (bounded reverse-mode memory, see :func:`snakejax.simulate`).
        unroll: ``jax.lax.scan`` unroll factor of the inner step loop.

    Blow-up handling is the reference's: a step giving a non-finite state or a generalized
    velocity ≥ ``system.blowup_speed`` is rejected per candidate, which freezes.
    """
    _check_method(method)
    stride = n_steps if stride is None else stride
    _check_steps(n_steps, stride)
    if isinstance(state, State):
        state = to_soa(state)
    B = check_soa_state(system, state)
    nj = system.spec.n_joints
    if isinstance(program, SoAPolicy):
        policy = program
    elif callable(program):
        policy = _TimeFunction(program)
    else:
        arr = jnp.asarray(program, system.dtype)
        if arr.shape != (n_steps, nj, B):
            raise ValueError(
                f"torque array must have shape (n_steps, n_joints, B) = ({n_steps}, {nj}, {B}) (batch last), "
                f"got {arr.shape}"
            )
        if not isinstance(arr, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(arr))):
            raise ValueError("torque array contains NaN or inf")
        policy = _TorqueArray(arr)
    geo = _Geo(system)
    dt = _as_dt(dt, system.dtype, B)

    def policy_fn(t, s, kin, pc):
        tau, pc = policy(t, s, pc)
        if jnp.shape(tau) != (nj, B):
            raise ValueError(f"torque program must return shape (n_joints, B) = ({nj}, {B}), got {jnp.shape(tau)}")
        return tau, pc

    (final, carry, bad, t_bad, depth), states = _scan(
        geo, state, policy_fn, policy.init(state), dt, n_steps, stride, remat, unroll
    )
    return SoATrajectory(states=states, final=final, blew_up=bad, blowup_time=t_bad, max_depth=depth, carry=carry)


# -------------------------------------------------------------------------------------------
# The march/pause objective, batch last.
# -------------------------------------------------------------------------------------------


def _pause_torque(cfg, q, qd):
    """:func:`snakejax.control.gait.pause_torque` on (nj, B)."""
    if cfg.pause == "pd":
        return -cfg.pause_torque * jnp.tanh((cfg.kp * q + cfg.kd * qd) / cfg.pause_torque)
    if cfg.switching == "smooth":
        return -cfg.pause_torque * jnp.tanh(q / cfg.straight_tol)
    return jnp.where(jnp.abs(q) > cfg.straight_tol, -cfg.pause_torque * jnp.sign(q), 0.0)


def _joint_torques(geo, weights, period, amplitude, t):
    """Tent-basis controller (:meth:`TentController.joint_torques`) for weights (nm, N, B)."""
    N = weights.shape[1]
    phase = t / period
    if N == 1:
        basis = jnp.ones((1,) + phase.shape, phase.dtype)
    else:
        nodes = (np.arange(N, dtype=geo.dtype) / np.asarray(N, geo.dtype)).reshape(N, 1)
        d = jnp.mod(phase[None] - nodes + 0.5, 1.0) - 0.5
        basis = jnp.maximum(0.0, 1.0 - N * jnp.abs(d))
    muscle = amplitude * _lead_reduce(jnp.add, (weights - 0.5) * basis[None], (1,))  # (nm, B)
    mm = geo.muscle_map
    rows = [_sum(_mul(mm[j][k], muscle[k]) for k in range(weights.shape[0])) for j in range(geo.nj)]
    return jnp.stack([jnp.broadcast_to(jnp.asarray(r, phase.dtype), phase.shape) for r in rows])


def _com(geo, kin):
    m = geo.mass
    mcol = np.asarray(m, geo.dtype).reshape(-1, 1) if not isinstance(m, jax.Array) else m[:, None]
    tot = float(np.sum(m)) if not isinstance(m, jax.Array) else jnp.sum(m)
    return [_lead_reduce(jnp.add, mcol * kin.pst[a], (0,)) / tot for a in range(3)]


def _roll_sin(geo, kin):
    _, n = geo.ground(kin.pst[0], kin.pst[1])
    y = [kin.Rst[a][1] for a in range(3)]
    return _lead_reduce(jnp.maximum, jnp.abs(_dot(y, n)), (0,))


def rollout_soa(
    system: System,
    thetas: Float[ArrayLike, "B P"],
    dt,
    n_steps: int,
    layout: ControllerLayout | None = None,
    config: ObjectiveConfig | None = None,
    state: State | SoAState | None = None,
    checkpoint_every: int | None = None,
    unroll: int = 1,
    record_every: int | None = None,
) -> Outcome:
    """:func:`snakejax.task.objective.rollout` for a batch of flat controllers ``thetas`` (B, n_params).

    Same gait (march/pause, hard or smooth switching), monitor (worst roll, end-of-window
    COM snapshot) and scoring; returns an :class:`~snakejax.task.objective.Outcome` whose fields
    have shape (B,), as ``vmap(rollout)`` would.  ``state`` is one reference ``State`` (shared),
    a ``State`` batch or an :class:`SoAState` (default: :func:`snakejax.initial_state`).

    ``record_every=k`` (``n_steps`` a multiple of k) also returns the :class:`SoAState` every
    k steps, stacked on a leading axis — recorded by the very step loop that is scored (the
    pictures of :func:`snakejax.task.evaluate.evaluate_trajectory`): ``(outcome, states)``.
    """
    from ..model.state import initial_state

    layout = ControllerLayout(n_muscles=system.spec.n_muscles) if layout is None else layout
    config = ObjectiveConfig() if config is None else config
    if layout.n_muscles != system.spec.n_muscles:
        raise ValueError(
            f"controller layout has {layout.n_muscles} muscles but the worm spec has {system.spec.n_muscles}"
        )
    f = system.dtype
    thetas = jnp.asarray(thetas, f)
    if thetas.ndim != 2 or thetas.shape[1] != layout.n_params:
        raise ValueError(f"thetas must have shape (B, {layout.n_params}) (candidates × parameters), got {thetas.shape}")
    B = thetas.shape[0]
    if state is None:
        state = initial_state(system)
    if isinstance(state, State):
        state = broadcast_soa(state, B) if jnp.ndim(state.pos) == 1 else to_soa(state)
    if check_soa_state(system, state) != B:
        raise ValueError(f"state batch {state.batch} does not match thetas batch {B}")
    if record_every is not None:
        if checkpoint_every is not None:
            raise ValueError("record_every and checkpoint_every cannot be combined")
        stride, remat, total = int(record_every), False, n_steps
        if stride < 1 or n_steps % stride:
            raise ValueError(f"record_every must be a positive integer dividing n_steps={n_steps}, got {record_every!r}")
    elif checkpoint_every is None:
        stride, remat, total = n_steps, False, n_steps
    else:
        k = int(checkpoint_every)
        if k < 1:
            raise ValueError(f"checkpoint_every must be a positive integer, got {checkpoint_every!r}")
        stride, remat, total = k, True, -(-n_steps // k) * k
    _check_steps(total, stride)
    geo = _Geo(system)
    dt = _as_dt(dt, f, B)
    cfg, n_cycles = config.gait, config.n_cycles
    weights = jnp.moveaxis(thetas[:, : layout.n_weights].reshape(B, layout.n_muscles, layout.n_nodes), 0, -1)
    period = thetas[:, layout.n_weights]
    amp = layout.amplitude

    def policy_fn(t, s, kin, pc):
        (marching, start, cycles), max_sin, end_com, end_time, done = pc
        if cfg.switching == "smooth":
            cycle = cfg.march_time + cfg.max_pause
            rel = t - start
            cyc = jnp.floor(rel / cycle)
            local = rel - cyc * cycle
            if cfg.blend_time > 0:
                ss = lambda x: (lambda y: y * y * (3.0 - 2.0 * y))(jnp.clip(x, 0.0, 1.0))  # noqa: E731
                gate = ss(local / cfg.blend_time) - ss((local - cfg.march_time) / cfg.blend_time)
            else:
                gate = (local < cfg.march_time).astype(local.dtype)
            tau = gate * _joint_torques(geo, weights, period, amp, local) + (1.0 - gate) * _pause_torque(cfg, s.q, s.qd)
            g = (local < cfg.march_time, start, cyc.astype(jnp.int32))
        else:
            elapsed = t - start
            march_over = marching & (elapsed >= cfg.march_time)
            settled = (_lead_reduce(jnp.maximum, jnp.abs(s.q), (0,)) < cfg.straight_tol) & (
                _lead_reduce(jnp.maximum, jnp.abs(s.qd), (0,)) < cfg.still_tol
            )
            pause_over = ~marching & ((elapsed >= cfg.max_pause) | settled)
            switch = march_over | pause_over
            marching = marching ^ switch
            start = jnp.where(switch, t, start)
            tau = jnp.where(marching, _joint_torques(geo, weights, period, amp, t - start), _pause_torque(cfg, s.q, s.qd))
            g = (marching, start, cycles + pause_over.astype(jnp.int32))
        finishing = (g[2] >= n_cycles) & ~done
        done_new = done | finishing
        tau = jnp.where(done_new, _pause_torque(cfg, s.q, s.qd), tau)
        roll = _roll_sin(geo, kin)
        com = _com(geo, kin)
        new = (
            g,
            jnp.where(done, max_sin, jnp.maximum(max_sin, roll)),
            jnp.where(finishing, jnp.stack(com), end_com),
            jnp.where(finishing, t, end_time),
            done_new,
        )
        return tau, new

    carry0 = (
        (jnp.ones(B, bool), state.time, jnp.zeros(B, jnp.int32)),
        jnp.zeros(B, f),
        jnp.zeros((3, B), f),
        jnp.zeros(B, f),
        jnp.zeros(B, bool),
    )
    (final, carry, blew, t_bad, _), records = _scan(geo, state, policy_fn, carry0, dt, total, stride, remat, unroll)
    _, max_sin, c_end, c_end_time, completed = carry
    kin0 = _Kin(geo, state)
    start_com = jnp.stack(_com(geo, kin0))
    uphill = _uphill(geo, start_com[0], start_com[1])
    end_com = jnp.where(completed, c_end, jnp.stack(_com(geo, _Kin(geo, final))))
    end_time = jnp.where(completed, c_end_time, final.time)
    distance = jnp.sum((end_com - start_com) * uphill, axis=0)
    outcome = score_outcome(system, config, distance, end_time - state.time, max_sin, completed, blew, t_bad,
                            c_end_time, state.time)
    return outcome if record_every is None else (outcome, records)


def _uphill(geo, x, y):
    """``Terrain.uphill`` at (x, y) (B,), as a (3, B) array."""
    _, n = geo.ground(x, y)
    n = [jnp.broadcast_to(jnp.asarray(c, geo.dtype), x.shape) for c in n]
    t = jnp.stack([n[2], jnp.zeros_like(n[0]), -n[0]])
    return t / jnp.sqrt(jnp.sum(t * t, axis=0))
