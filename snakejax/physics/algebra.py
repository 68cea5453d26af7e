"""Trace-time scalar algebra, materialisation barriers and the fast-math compile.

The engine writes every 3-vector and 3×3 / 6×6 matrix of the per-candidate algorithm as a
Python list of arrays of the batch shape (``(*batch)``, or ``(nb, *batch)`` for all bodies
at once), and expands every product by hand: the loops over joints, rows and columns are
Python loops that unroll at trace time.  There is no ``dot_general``, ``einsum`` or ``vmap``
in a step, so XLA fuses it into large elementwise loops over the candidates, and every
candidate's arithmetic is independent of its batch position and of the batch size.

A *scalar* here is a Python float (a constant known at trace time) or an array broadcastable
against the batch.  Products with exact 0 and ±1 are folded away at trace time, so the
sparsity of the default model (hinges about +y, diagonal inertias, a flat plane) costs
nothing, while general axes and traced parameters still work (they only cost more).

Conventions: spatial motion vectors are ``[ω; v]`` (angular first), spatial forces ``[n; f]``;
quaternions are ``(w, x, y, z)`` and rotate body to world.
"""

from __future__ import annotations

import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

TINY = 1e-30
"""Floor under square roots and divisors that may vanish (a friction spring of zero stiffness)."""

# -------------------------------------------------------------------------------------------
# Folding scalar ops.
# -------------------------------------------------------------------------------------------


def is_const(x) -> bool:
    """A trace-time constant (Python number), as opposed to an array."""
    return isinstance(x, (int, float))


def is_zero(x) -> bool:
    return is_const(x) and x == 0


def mul(a, b):
    if is_zero(a) or is_zero(b):
        return 0.0
    if is_const(a):
        if a == 1:
            return b
        if a == -1:
            return -b
    if is_const(b):
        if b == 1:
            return a
        if b == -1:
            return -a
    return a * b


def add(a, b):
    if is_zero(a):
        return b
    if is_zero(b):
        return a
    return a + b


def sub(a, b):
    if is_zero(b):
        return a
    if is_zero(a):
        return -b
    return a - b


def neg(x):
    return 0.0 if is_zero(x) else -x


def total(terms):
    """Sum of an iterable of scalars (left to right, so the rounding is fixed)."""
    out = 0.0
    for t in terms:
        out = add(out, t)
    return out


def recip(x):
    return 1.0 / x


# -------------------------------------------------------------------------------------------
# 3-vectors and small matrices as nested lists.
# -------------------------------------------------------------------------------------------


def dot(a, b):
    return total(mul(x, y) for x, y in zip(a, b, strict=True))


def scale(v, s):
    return [mul(x, s) for x in v]


def vadd(a, b):
    return [add(x, y) for x, y in zip(a, b, strict=True)]


def vsub(a, b):
    return [sub(x, y) for x, y in zip(a, b, strict=True)]


def cross(a, b):
    return [
        sub(mul(a[1], b[2]), mul(a[2], b[1])),
        sub(mul(a[2], b[0]), mul(a[0], b[2])),
        sub(mul(a[0], b[1]), mul(a[1], b[0])),
    ]


def transpose(M):
    return [list(r) for r in zip(*M, strict=True)]


def matvec(M, v):
    return [dot(row, v) for row in M]


def matTvec(M, v):
    """``Mᵀ v``."""
    return [dot([M[k][i] for k in range(len(M))], v) for i in range(len(M[0]))]


def matmul(A, B):
    Bt = transpose(B)
    return [[dot(row, col) for col in Bt] for row in A]


def sym(upper: Callable):
    """Full symmetric 3×3 from ``upper(i, j)`` evaluated for i <= j only."""
    M = [[None] * 3 for _ in range(3)]
    for i in range(3):
        for j in range(i, 3):
            M[i][j] = M[j][i] = upper(i, j)
    return M


def skew(v):
    """Matrix of the cross product: ``matvec(skew(a), b) == cross(a, b)``."""
    return [[0.0, neg(v[2]), v[1]], [v[2], 0.0, neg(v[0])], [neg(v[1]), v[0], 0.0]]


EYE3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def axis_angle(u, c, s):
    """Rodrigues' rotation about the unit axis ``u`` with ``c = cos q``, ``s = sin q``:
    ``I + s [u]× + (1 − c) [u]×²`` (active, right-handed)."""
    k = skew(u)
    kk = matmul(k, k)
    omc = 1.0 - c
    return [[add(add(EYE3[a][b], mul(s, k[a][b])), mul(omc, kk[a][b])) for b in range(3)] for a in range(3)]


def spd_solve(M, b):
    """Solve ``M x = b`` for a symmetric positive-definite n×n ``M`` by an unrolled LDLᵀ
    (no pivoting, no square roots; identical code in every lane)."""
    n = len(b)
    L = [[None] * n for _ in range(n)]
    inv_d = [None] * n
    D = [None] * n
    for j in range(n):
        D[j] = sub(M[j][j], total(mul(mul(L[j][k], L[j][k]), D[k]) for k in range(j)))
        inv_d[j] = 1.0 / D[j]
        for i in range(j + 1, n):
            L[i][j] = mul(sub(M[i][j], total(mul(mul(L[i][k], L[j][k]), D[k]) for k in range(j))), inv_d[j])
    y = [None] * n
    for i in range(n):
        y[i] = sub(b[i], total(mul(L[i][k], y[k]) for k in range(i)))
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = sub(mul(y[i], inv_d[i]), total(mul(L[k][i], x[k]) for k in range(i + 1, n)))
    return x


# -------------------------------------------------------------------------------------------
# Quaternions (w, x, y, z), as lists of four scalars.
# -------------------------------------------------------------------------------------------


def quat_matrix(q):
    """Rotation matrix (body → world) of a unit quaternion."""
    w, x, y, z = q
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def quat_mul(a, b):
    """Hamilton product ``a ⊗ b``."""
    aw, av = a[0], a[1:]
    bw, bv = b[0], b[1:]
    w = sub(mul(aw, bw), dot(av, bv))
    return [w] + vadd(vadd(scale(bv, aw), scale(av, bw)), cross(av, bv))


def quat_exp(phi):
    """Unit quaternion of the rotation vector ``phi`` (rad): ``[cos(θ/2), sin(θ/2) φ/θ]``,
    with its Taylor series below θ² = 1e-12 (finite gradients at rest)."""
    th2 = dot(phi, phi)
    small = th2 < 1e-12
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    half = 0.5 * th
    s = jnp.where(small, 0.5 - th2 / 48.0, jnp.sin(half) / th)
    c = jnp.where(small, 1.0 - th2 / 8.0, jnp.cos(half))
    return [c] + scale(phi, s)


def quat_normalize(q):
    inv = 1.0 / jnp.sqrt(dot(q, q))
    return [x * inv for x in q]


# -------------------------------------------------------------------------------------------
# Rows, reductions and stacking over leading (non-batch) axes.
# -------------------------------------------------------------------------------------------


def rows(x, n_lead: int = 1):
    """The array ``x`` (lead..., *batch) as the list of its rows over the first ``n_lead`` axes."""
    shape = jnp.shape(x)
    lead = int(np.prod(shape[:n_lead]))
    flat = jnp.reshape(x, (lead,) + tuple(shape[n_lead:]))
    if lead == 1:
        return [flat[0]]
    return list(_unstack(flat))


@jax.custom_jvp
def _unstack(x):
    # Slices in the primal (XLA:CPU fuses them into their consumers; a split it does not) ...
    return tuple(x[i] for i in range(x.shape[0]))


@_unstack.defjvp
def _unstack_jvp(primals, tangents):
    # ... and one split on the tangents, which reverse mode transposes into one concatenate
    # (each slice would transpose into a zero-padded copy of the whole array: lead² work).
    (x,), (dx,) = primals, tangents
    n = x.shape[0]
    return _unstack(x), tuple(jnp.squeeze(r, 0) for r in jax.lax.split(dx, (1,) * n))


def tree_reduce(op, xs):
    """Pairwise ``op``-reduction of a list of arrays (a balanced tree of elementwise ops)."""
    xs = list(xs)
    if not xs:
        raise ValueError("tree_reduce of an empty list")
    while len(xs) > 1:
        xs = [op(xs[i], xs[i + 1]) if i + 1 < len(xs) else xs[i] for i in range(0, len(xs), 2)]
    return xs[0]


def lead_reduce(op, x, axes: tuple[int, ...]):
    """``op``-reduce ``x`` over the contiguous leading (non-batch) ``axes``, e.g. ``(0,)``, ``(1,)``
    or ``(0, 1)``, as an elementwise tree over row slices.

    XLA:CPU emits a reduction over non-minor axes as a strided, unvectorised loop; summing
    contiguous row slices instead is one vectorised elementwise fusion, and the order of
    the sum is fixed (the same bits for a candidate in any batch).
    """
    axes = tuple(sorted(int(a) for a in axes))
    k = len(axes)
    if axes != tuple(range(axes[0], axes[0] + k)) or any(a < 0 or a >= jnp.ndim(x) for a in axes):
        raise ValueError(f"lead_reduce needs contiguous leading axes, got {axes} for shape {jnp.shape(x)}")
    x = jnp.moveaxis(x, axes, tuple(range(k))) if axes[0] else x
    return tree_reduce(op, rows(x, k))


def stack_like(xs, like):
    """Stack scalars (arrays or constants) into one (n, *like.shape) array."""
    return jnp.stack([jnp.broadcast_to(jnp.asarray(x, like.dtype), like.shape) for x in xs])


# -------------------------------------------------------------------------------------------
# Materialisation barriers.
# -------------------------------------------------------------------------------------------

BARRIERS = True
"""Whether :func:`barrier` materialises (``experiments/profile_step.py`` toggles it; the
fused kernel traces without them: they are fusion hints for XLA and never change a value)."""

POINT_BRANCHES = False
"""Whether a single candidate's contact law runs under one ``lax.cond`` per point
(:func:`snakejax.physics.contact.contact_wrenches`).  Off for XLA; the fused kernel traces
with it on and lowers each conditional to a branch that lane groups off contact skip."""


def barrier(tree):
    """Materialise the array leaves of ``tree`` once, keeping trace-time constants.

    XLA:CPU fuses every elementwise producer into each of its consumers, so across the
    unrolled chain algorithms shared intermediates would be recomputed once per consumer
    (sin/cos of the joint angles ~20× per step), and ``lax.optimization_barrier`` does not
    stop that on CPU.  A ``lax.cond`` does: its operands are materialised.  Both branches
    return the operands unchanged (``x + (x − x)`` is ``x`` for finite x and non-finite
    otherwise, so the predicate, any runtime bit, never changes a result and blow-ups stay
    detectable); the second branch only keeps XLA from removing the conditional.  Reverse
    mode transposes it into another ``cond``, so the backward pass is materialised at the
    same points.
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    idx = [i for i, x in enumerate(leaves) if not is_const(x)]
    if not idx or not BARRIERS:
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


def _never_magic(x):
    """A predicate XLA cannot fold that is true for every value but one NaN bit pattern (the
    identity branch of :func:`barrier` then runs; the predicate must not depend on the sign
    of the data, or the branch taken, one thunk per array, would vary)."""
    if x.dtype == jnp.float64:
        bits, magic = jax.lax.bitcast_convert_type(x, jnp.int64), 0x7FF5A5A5A5A5A5A5
    elif x.dtype == jnp.float32:
        bits, magic = jax.lax.bitcast_convert_type(x, jnp.int32), 0x7FA5A5A5
    else:
        return jnp.asarray(x, jnp.float32) != jnp.float32(0.123456789)
    return bits != jnp.asarray(magic, bits.dtype)


# -------------------------------------------------------------------------------------------
# Compiling engine programs.
# -------------------------------------------------------------------------------------------

FAST_MATH_OPTIONS = {
    "xla_cpu_enable_fast_math": True,
    "xla_cpu_fast_math_honor_nans": True,
    "xla_cpu_fast_math_honor_infs": True,
}
"""XLA:CPU options :func:`jit` compiles with by default: LLVM fast math (reassociation,
contraction, reciprocal multiplication, approximate transcendentals) with NaN and infinity
semantics kept, so blow-ups are still detected.  It also lets XLA drop the copies each
:func:`barrier` conditional otherwise makes of its operands.  Every op is still per
candidate, so a batch whose size obeys :func:`fast_math_safe` keeps lanes bit-identical."""

FAST_MATH_LANES = 64
"""Batch multiple that keeps fast-math programs lane-independent.  XLA:CPU runs each
elementwise loop as an unrolled vector body plus a remainder loop; without fast math both
round alike, with it (contraction, reassociation) they need not.  With the batch a multiple
of 64 every lane runs the loop body."""


def fast_math_safe(batch: int, n_devices: int = 1) -> bool:
    """Whether ``batch`` candidates split evenly over ``n_devices`` keep every lane of every
    device in the vectorised loop body (see :data:`FAST_MATH_LANES`)."""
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


def isqrt_steps(n: int) -> int:
    """Block length k ≈ √n that minimises the O(n/k + k) states a checkpointed scan stores."""
    return max(1, int(math.isqrt(int(n))))
