"""Terrain: the ground the worm walks on, behind an elementwise height/normal interface.

A terrain answers two questions at horizontal points (x, y), arrays of any one shape (every
contact point of every candidate at once): the ground height ``h(x, y)`` and the outward unit
normal ``n(x, y)``, returned component first as a tuple ``(n_x, n_y, n_z)`` of arrays of
that shape (or broadcastable to it).  Contact uses the first-order signed distance
``φ(p) = (p_z − h(x, y)) · n_z``, exact for a plane, so a height field only needs to implement
:meth:`Terrain.height` and :meth:`Terrain.normal` with elementwise JAX operations.

Every terrain also names its **base plane** (:meth:`Terrain.base_normal`,
:meth:`Terrain.base_height`): the plane the relief sits on.  The worm starts lying on the
base plane, lifted just clear of the relief under it (so it never starts inside a bump), and
the objective measures advance along the base plane (:meth:`Terrain.uphill`,
:meth:`Terrain.forward`).

Terrains here:

* :class:`Plane` — a slope (the original's terrains);
* :class:`Bumps` — seeded smooth bumps on a slope (amplitude, width, density), procedural
  and elementwise, so each candidate of a batch may have its own field (``seed`` of the
  batch's shape: domain randomisation);
* :class:`HeightField` — a user array on a regular grid, bicubic (Catmull–Rom) with exact
  normals.
"""

from __future__ import annotations

import abc
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int


class Terrain(eqx.Module):
    """Interface: ground height and unit normal at horizontal points (elementwise)."""

    @abc.abstractmethod
    def height(self, x: Float[ArrayLike, "*s"], y: Float[ArrayLike, "*s"]) -> Float[Array, "*s"]:
        """Ground height (length units) below each point."""

    @abc.abstractmethod
    def normal(self, x: Float[ArrayLike, "*s"], y: Float[ArrayLike, "*s"]) -> tuple[Array, Array, Array]:
        """Outward unit normal ``(n_x, n_y, n_z)``, each broadcastable to the shape of ``x``."""

    def ground(self, x, y) -> tuple[Array, tuple[Array, Array, Array]]:
        """``(height, normal)`` at once (what contact asks for); a height field overrides it to
        evaluate its surface once."""
        return self.height(x, y), self.normal(x, y)

    def base_normal(self, x, y) -> tuple[Array, Array, Array]:
        """Unit normal of the base plane (default: the terrain's own normal)."""
        return self.normal(x, y)

    def base_height(self, x, y) -> Array:
        """Height of the base plane (default: the terrain's own height)."""
        return self.height(x, y)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Batch shape of a family of terrains (one per candidate); ``()`` for one terrain."""
        return ()

    seeded = False
    """Whether :meth:`reseeded` draws other fields (a procedural terrain)."""

    has_peaks = False
    """Whether :meth:`peaks` names the relief's peaks (the faces' contact probes,
    :mod:`snakejax.physics.relief`)."""

    def peak_window(self, reach) -> tuple[int, int]:
        """Half-widths ``(r_x, r_y)`` (static) of the window of lattice cells :meth:`peak` searches
        around a point for peaks within ``reach``: ``K = (2 r_x + 1)(2 r_y + 1)`` slots; ``(0, 0)``
        (no slot) for a terrain without peaks (a plane: its corners alone are exact)."""
        return (0, 0)

    def peak(self, x, y, reach, di, dj):
        """The peak in slot ``(di, dj)`` of the window around each point (x, y) (integer offsets,
        scalars, may be traced): ``(c_x, c_y, on)`` of the shape of ``x``, ``on`` marking a real peak
        within horizontal distance ``reach``."""
        raise NotImplementedError(f"{type(self).__name__} has no peaks")

    def peaks(self, x, y, reach):
        """Every slot's peak (:meth:`peak`) stacked: ``(c_x, c_y, on)`` of shape ``(K, *shape)``,
        slots in row-major order of ``(di, dj)``; ``None`` for a terrain without peaks."""
        rx, ry = self.peak_window(reach)
        if not self.has_peaks:
            return None
        slots = [self.peak(x, y, reach, jnp.int32(di), jnp.int32(dj))
                 for di in range(-rx, rx + 1) for dj in range(-ry, ry + 1)]
        return tuple(jnp.stack(v) for v in zip(*slots, strict=True))

    def reseeded(self, seed) -> "Terrain":
        """The same terrain family with field ``seed`` (an integer array of any batch shape);
        a terrain without seeds returns itself."""
        return self

    def uphill(self, x, y) -> tuple[Array, Array, Array]:
        """Unit tangent of the base plane in the x-z plane pointing towards +x (the travel
        direction): ``(n_z, 0, −n_x) / |·|``, component first."""
        n = self.base_normal(x, y)
        shape = jnp.broadcast_shapes(jnp.shape(x), *(jnp.shape(c) for c in n))
        tx, tz = jnp.broadcast_to(n[2], shape), jnp.broadcast_to(-n[0], shape)
        inv = 1.0 / jnp.sqrt(tx * tx + tz * tz)
        return tx * inv, jnp.zeros_like(tx), tz * inv

    def forward(self, x, y, heading) -> tuple[Array, Array, Array]:
        """Unit tangent of the base plane whose horizontal projection points along
        ``heading`` (rad from +x, counter-clockwise seen from above), component first.

        ``heading = 0`` is :meth:`uphill`.  The tangent is ``e − (e·n) n`` normalised, with
        ``e = (cos ψ, sin ψ, 0)`` and ``n`` the base normal.
        """
        n = self.base_normal(x, y)
        shape = jnp.broadcast_shapes(jnp.shape(x), *(jnp.shape(c) for c in n))
        n = [jnp.broadcast_to(c, shape) for c in n]
        e = (math.cos(heading), math.sin(heading), 0.0)
        en = e[0] * n[0] + e[1] * n[1]
        t = [e[k] - en * n[k] for k in range(3)]
        inv = 1.0 / jnp.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
        return t[0] * inv, t[1] * inv, t[2] * inv


class Plane(Terrain):
    """A plane through the origin rising ``slope`` per unit of +x (slope ratio s = tan θ).

    ``slope`` is a traced leaf, so a batch of terrains is ``vmap``-able; the constructor takes a
    scalar, and a (*batch) slope set with ``eqx.tree_at`` is one plane per candidate (batch
    last, see :attr:`Terrain.batch_shape`).  Gravity stays along −z; the ground tilts.
    """

    slope: Float[Array, ""]

    def __init__(self, slope=0.0):
        slope = jnp.asarray(slope, dtype=jnp.result_type(float))
        if slope.shape != ():
            raise ValueError(f"Plane.slope must be a scalar, got shape {slope.shape}")
        self.slope = slope

    def height(self, x, y):
        return self.slope * jnp.asarray(x)

    def normal(self, x, y):
        return _plane_normal(self.slope)

    @property
    def batch_shape(self):
        # One slope per candidate (a (*batch) leaf set with eqx.tree_at) is a family of planes.
        return tuple(jnp.shape(self.slope))


BUMP_HEIGHT, BUMP_WIDTH, BUMP_DENSITY = 0.05, 0.5, 0.5
"""Default bump field (length units; fraction of cells): bumps up to 5 % of the cube side, 1 wide."""


def _plane_normal(slope):
    """Unit normal ``(−s, 0, 1)/√(1 + s²)`` of a plane rising ``slope`` per unit +x."""
    inv = 1.0 / jnp.sqrt(1.0 + slope * slope)
    return -slope * inv, jnp.zeros_like(slope), inv


def _gradient_normal(hx, hy):
    """Unit normal ``(−h_x, −h_y, 1)/|·|`` of a surface z = h(x, y) from its gradient."""
    inv = jax.lax.rsqrt(1.0 + hx * hx + hy * hy)
    return -hx * inv, -hy * inv, inv


def _scalar(name, x, minimum=None, positive=False):
    """A float leaf that must be a finite scalar (checked when concrete)."""
    x = jnp.asarray(x, dtype=jnp.result_type(float))
    if x.shape != ():
        raise ValueError(f"{name} must be a scalar, got shape {x.shape}")
    if not isinstance(x, jax.core.Tracer):
        v = float(x)
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v!r}")
        if positive and not v > 0:
            raise ValueError(f"{name} must be > 0, got {v!r}")
        if minimum is not None and v < minimum:
            raise ValueError(f"{name} must be >= {minimum:g}, got {v!r}")
    return x


# Integer hashing (lowbias32 by Chris Wellons' hash prospector): uint32 in, uint32 out.
_M1, _M2 = np.uint32(0x7FEB352D), np.uint32(0x846CA68B)
_KX, _KY, _KS = np.uint32(0x9E3779B1), np.uint32(0x85EBCA77), np.uint32(0xC2B2AE3D)


def _mix(h):
    h = h ^ (h >> 16)
    h = h * _M1
    h = h ^ (h >> 15)
    h = h * _M2
    return h ^ (h >> 16)


def _unit_pair(h, dtype):
    """Two uniforms in [0, 1) from the halves of a uint32 hash."""
    scale = 1.0 / 65536.0
    return (h >> 16).astype(dtype) * scale, (h & np.uint32(0xFFFF)).astype(dtype) * scale


class Bumps(Terrain):
    """Seeded smooth bumps on a plane of ``slope`` (rise per unit +x).

    The ground is ``h(x, y) = slope·x + Σ_k a_k b(|p − c_k| / width)`` with the compact,
    twice continuously differentiable bump ``b(r) = (1 − r²)³`` for ``r < 1`` (0 beyond).
    Bump centres come from a square lattice of cell side ``2·width``: each cell holds a bump
    with probability ``density``, centred uniformly inside the cell, of height ``a_k``
    uniform in ``[H/2, H]``.  Every draw is an integer hash of (cell, ``seed``), so
    the field is procedural (no table), identical on every run, and elementwise: a point
    only sees the four cells nearest it (a bump reaches at most half a cell past its own).

    Attributes:
        slope: base-plane slope ratio (scalar).
        bump_height: largest bump height H ≥ 0 (length units, scalar; argument ``height``).
        bump_width: bump radius W > 0 (length units, scalar; argument ``width``); bumps are
            2W across, one per (2W)² cell at density 1.
        density: fraction of cells with a bump, in [0, 1] (scalar).
        seed: which field (uint32): a scalar, or the candidates' batch shape ``(*batch)``
            for one field per candidate.
        peak_width: the width given when the field was made (static): it sets how many
            lattice cells :meth:`peak_window` searches.

    The base plane is the slope.
    """

    slope: Float[Array, ""]
    bump_height: Float[Array, ""]
    bump_width: Float[Array, ""]
    density: Float[Array, ""]
    seed: Int[Array, " *batch"]
    peak_width: float = eqx.field(static=True)

    def __init__(self, height=BUMP_HEIGHT, width=BUMP_WIDTH, density=BUMP_DENSITY, seed=0, slope=0.0):
        self.slope = _scalar("Bumps.slope", slope)
        self.bump_height = _scalar("Bumps.height", height, minimum=0.0)
        self.bump_width = _scalar("Bumps.width", width, positive=True)
        # How many lattice cells :meth:`peak_window` searches is static (set by the width given here),
        # so a traced width (a kernel input) does not change the program.
        self.peak_width = BUMP_WIDTH if isinstance(self.bump_width, jax.core.Tracer) else float(self.bump_width)
        self.density = _scalar("Bumps.density", density, minimum=0.0)
        if not isinstance(self.density, jax.core.Tracer) and float(self.density) > 1.0:
            raise ValueError(f"Bumps.density must be in [0, 1], got {float(self.density)!r}")
        seed = jnp.asarray(seed)
        if not jnp.issubdtype(seed.dtype, jnp.integer):
            raise ValueError(f"Bumps.seed must be an integer or an integer array, got dtype {seed.dtype}")
        self.seed = seed.astype(jnp.uint32)

    def _bump(self, i, j, cell, seed_h, f):
        """Centre ``(c_x, c_y)`` and height (0: no bump) of the bump in lattice cell (i, j)."""
        k = _mix((i.astype(jnp.uint32) * _KX) ^ (j.astype(jnp.uint32) * _KY) ^ seed_h)
        u_x, u_y = _unit_pair(k, f)
        u_on, u_a = _unit_pair(_mix(k ^ _KS), f)
        cx = (i.astype(f) + u_x) * cell
        cy = (j.astype(f) + u_y) * cell
        amp = jnp.where(u_on < self.density.astype(f), self.bump_height.astype(f) * (0.5 + 0.5 * u_a), 0.0)
        return cx, cy, amp

    has_peaks = True

    def peak_window(self, reach) -> tuple[int, int]:
        """``r = ceil(reach / 2W)`` lattice cells each way (1 to 3; W the width this field was made
        with, :attr:`peak_width`): every bump whose centre lies within ``reach`` of a point is in
        the ``(2r + 1)²`` cells around the cell holding it."""
        r = min(3, max(1, math.ceil(float(reach) / (2.0 * self.peak_width))))
        return (r, r)

    def peak(self, x, y, reach, di, dj):
        """The bump of lattice cell ``(i + di, j + dj)``, (i, j) the cell holding (x, y): its centre
        and whether it holds a bump whose centre lies within ``reach`` (horizontally)."""
        x, y = jnp.asarray(x), jnp.asarray(y)
        f = x.dtype
        cell = 2.0 * self.bump_width.astype(f)
        inv_cell = 1.0 / cell
        i = jnp.floor(x * inv_cell).astype(jnp.int32) + di
        j = jnp.floor(y * inv_cell).astype(jnp.int32) + dj
        cx, cy, amp = self._bump(i, j, cell, self.seed * _KS, f)
        near = (cx - x) ** 2 + (cy - y) ** 2 <= reach * reach
        return cx, cy, near & (amp > 0)

    def _field(self, x, y):
        """Bump height and its gradient (h, h_x, h_y) at (x, y), without the slope."""
        x, y = jnp.asarray(x), jnp.asarray(y)
        f = x.dtype
        w = self.bump_width.astype(f)
        cell = 2.0 * w
        inv_cell = 1.0 / cell
        # The two nearest cells per axis: floor(x/c − ½) and the one after.
        i0 = jnp.floor(x * inv_cell - 0.5).astype(jnp.int32)
        j0 = jnp.floor(y * inv_cell - 0.5).astype(jnp.int32)
        seed_h = self.seed * _KS
        inv_w2 = 1.0 / (w * w)
        h = hx = hy = 0.0
        for di in (0, 1):
            for dj in (0, 1):
                cx, cy, amp = self._bump(i0 + di, j0 + dj, cell, seed_h, f)
                dx, dy = x - cx, y - cy
                s = (dx * dx + dy * dy) * inv_w2
                inside = s < 1.0
                one_s = jnp.where(inside, 1.0 - s, 0.0)
                g = amp * one_s * one_s  # a (1 − s)²
                h = h + g * one_s
                # d/dx a(1 − s)³ = −6 a (1 − s)² dx / W²
                hx = hx - 6.0 * g * dx * inv_w2
                hy = hy - 6.0 * g * dy * inv_w2
        return h, hx, hy

    def ground(self, x, y):
        h, hx, hy = self._field(x, y)
        s = self.slope.astype(h.dtype)
        return s * jnp.asarray(x) + h, _gradient_normal(hx + s, hy)

    def height(self, x, y):
        return self.ground(x, y)[0]

    def normal(self, x, y):
        return self.ground(x, y)[1]

    def base_normal(self, x, y):
        return _plane_normal(self.slope)

    def base_height(self, x, y):
        return self.slope * jnp.asarray(x)

    @property
    def batch_shape(self):
        return tuple(self.seed.shape)

    seeded = True

    def reseeded(self, seed):
        seed = jnp.asarray(seed)
        if not jnp.issubdtype(seed.dtype, jnp.integer):
            raise ValueError(f"Bumps seed must be an integer array, got dtype {seed.dtype}")
        return eqx.tree_at(lambda t: t.seed, self, seed.astype(jnp.uint32))


class HeightField(Terrain):
    """A user height array on a regular grid, interpolated bicubically (Catmull–Rom).

    ``heights[i, j]`` is the ground at ``(x0 + i·dx, y0 + j·dy)``.  Between samples the
    surface is the Catmull–Rom bicubic (it passes through the samples and is continuously
    differentiable, so the normal is continuous); the normal is its exact gradient's.
    Outside the grid the edge samples extend (clamped indices).  The base plane is z = 0
    with +x uphill.

    Attributes:
        heights: (nx, ny) samples, nx, ny ≥ 2, finite (length units).
        peak_mask: (nx, ny) 1.0 at the samples higher than all their neighbours (the relief's
            peaks, :meth:`peaks`), computed from ``heights`` when the field is made.
        origin: (x0, y0) of sample [0, 0].  spacing: (dx, dy) > 0.
    """

    heights: Float[Array, "nx ny"]
    peak_mask: Float[Array, "nx ny"]
    origin: tuple[float, float] = eqx.field(static=True)
    spacing: tuple[float, float] = eqx.field(static=True)

    def __init__(self, heights, origin=(0.0, 0.0), spacing=(1.0, 1.0)):
        arr = np.asarray(heights, dtype=float)
        if arr.ndim != 2:
            raise ValueError(f"HeightField.heights must be a 2-D array (nx, ny), got rank {arr.ndim}")
        if min(arr.shape) < 2:
            raise ValueError(f"HeightField.heights needs at least 2 samples per axis, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            i, j = np.argwhere(~np.isfinite(arr))[0]
            raise ValueError(f"HeightField.heights[{i}, {j}] is not finite: {arr[i, j]!r}")
        origin = tuple(float(v) for v in origin)
        spacing = tuple(float(v) for v in spacing)
        if len(origin) != 2 or not all(math.isfinite(v) for v in origin):
            raise ValueError(f"HeightField.origin must be two finite numbers, got {origin!r}")
        if len(spacing) != 2 or not all(math.isfinite(v) and v > 0 for v in spacing):
            raise ValueError(f"HeightField.spacing must be two positive numbers, got {spacing!r}")
        self.heights = jnp.asarray(arr, dtype=jnp.result_type(float))
        self.peak_mask = jnp.asarray(_local_maxima(arr), dtype=jnp.result_type(float))
        self.origin, self.spacing = origin, spacing

    has_peaks = True

    def peak_window(self, reach) -> tuple[int, int]:
        """``ceil(reach / spacing)`` samples each way around the nearest sample, at most 4 (on a grid
        finer than ``reach / 4`` the peaks further than 4 samples from a segment's centre are not
        probed)."""
        (dx, dy) = self.spacing
        return (min(4, max(1, math.ceil(float(reach) / dx))), min(4, max(1, math.ceil(float(reach) / dy))))

    def peak(self, x, y, reach, di, dj):
        """The sample ``(i + di, j + dj)``, (i, j) the sample nearest (x, y): a peak where it lies
        in the grid, within ``reach`` and is a strict local maximum (higher than each of its up
        to 8 neighbours; :attr:`peak_mask`)."""
        x, y = jnp.asarray(x), jnp.asarray(y)
        f = x.dtype
        nx, ny = self.heights.shape
        (x0, y0), (dx, dy) = self.origin, self.spacing
        i = jnp.floor((x - x0) / dx + 0.5).astype(jnp.int32) + di
        j = jnp.floor((y - y0) / dy + 0.5).astype(jnp.int32) + dj
        inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        k = jnp.clip(i, 0, nx - 1) * ny + jnp.clip(j, 0, ny - 1)
        cx, cy = x0 + i.astype(f) * dx, y0 + j.astype(f) * dy
        near = (cx - x) ** 2 + (cy - y) ** 2 <= reach * reach
        return cx, cy, inside & near & (self.peak_mask.astype(f).ravel()[k] > 0.5)

    def _surface(self, x, y):
        """(h, h_x, h_y) of the bicubic at (x, y)."""
        x, y = jnp.asarray(x), jnp.asarray(y)
        f = x.dtype
        nx, ny = self.heights.shape
        grid = self.heights.astype(f).ravel()
        u = (x - self.origin[0]) / self.spacing[0]
        v = (y - self.origin[1]) / self.spacing[1]
        # Clamp to the grid (edges extend), then split into cell index and fraction.
        u = jnp.clip(u, 0.0, nx - 1.0)
        v = jnp.clip(v, 0.0, ny - 1.0)
        iu = jnp.clip(jnp.floor(u), 0, nx - 2).astype(jnp.int32)
        iv = jnp.clip(jnp.floor(v), 0, ny - 2).astype(jnp.int32)
        s, t = u - iu.astype(f), v - iv.astype(f)
        ws, dws = _catmull_rom(s)
        wt, dwt = _catmull_rom(t)
        h = hu = hv = 0.0
        for a in range(4):
            ia = jnp.clip(iu + (a - 1), 0, nx - 1)
            for b in range(4):
                ib = jnp.clip(iv + (b - 1), 0, ny - 1)
                z = grid[ia * ny + ib]
                h = h + ws[a] * wt[b] * z
                hu = hu + dws[a] * wt[b] * z
                hv = hv + ws[a] * dwt[b] * z
        return h, hu / self.spacing[0], hv / self.spacing[1]

    def ground(self, x, y):
        h, hx, hy = self._surface(x, y)
        return h, _gradient_normal(hx, hy)

    def height(self, x, y):
        return self._surface(x, y)[0]

    def normal(self, x, y):
        return self.ground(x, y)[1]

    def base_normal(self, x, y):
        return 0.0, 0.0, 1.0

    def base_height(self, x, y):
        return jnp.zeros_like(jnp.asarray(x))



def _local_maxima(a: np.ndarray) -> np.ndarray:
    """1.0 where a sample is higher than each of its (up to 8) neighbours, else 0.0."""
    pad = np.pad(a, 1, constant_values=-np.inf)
    nx, ny = a.shape
    peak = np.ones(a.shape, bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:
                peak &= a > pad[1 + di:1 + di + nx, 1 + dj:1 + dj + ny]
    return peak.astype(float)


def _catmull_rom(s):
    """Catmull–Rom weights of samples −1, 0, 1, 2 at fraction ``s`` and their s-derivatives."""
    s2, s3 = s * s, s * s * s
    w = [0.5 * (-s3 + 2 * s2 - s), 0.5 * (3 * s3 - 5 * s2 + 2), 0.5 * (-3 * s3 + 4 * s2 + s), 0.5 * (s3 - s2)]
    dw = [0.5 * (-3 * s2 + 4 * s - 1), 0.5 * (9 * s2 - 10 * s), 0.5 * (-9 * s2 + 8 * s + 1), 0.5 * (3 * s2 - 2 * s)]
    return w, dw


TERRAIN_KINDS = ("flat", "slope", "bumps")
"""Terrain names of the command line and of ``TrainConfig.terrain``."""


def make_terrain(kind: str = "flat", slope: float = 0.0, bump_height: float = BUMP_HEIGHT,
                 bump_width: float = BUMP_WIDTH, bump_density: float = BUMP_DENSITY, seed: int = 0) -> Terrain:
    """The terrain called ``kind`` (:data:`TERRAIN_KINDS`): ``"flat"`` and ``"slope"`` are a
    :class:`Plane` of ``slope`` (``"flat"`` requires slope 0), ``"bumps"`` is :class:`Bumps`
    over that slope.  Bad values raise ``ValueError`` naming the option."""
    if kind not in TERRAIN_KINDS:
        raise ValueError(f"terrain must be one of {TERRAIN_KINDS}, got {kind!r}")
    if not math.isfinite(slope):
        raise ValueError(f"slope must be finite, got {slope!r}")
    if kind == "flat" and slope != 0.0:
        raise ValueError(f"terrain 'flat' has slope 0; use terrain 'slope' for slope {slope:g}")
    if kind in ("flat", "slope"):
        return Plane(slope)
    if not (math.isfinite(bump_height) and bump_height >= 0):
        raise ValueError(f"bump height must be >= 0 (length units), got {bump_height!r}")
    if not (math.isfinite(bump_width) and bump_width > 0):
        raise ValueError(f"bump width must be > 0 (length units), got {bump_width!r}")
    if not (math.isfinite(bump_density) and 0 <= bump_density <= 1):
        raise ValueError(f"bump density must be in [0, 1], got {bump_density!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
        raise ValueError(f"terrain seed must be an integer in [0, 2**32), got {seed!r}")
    return Bumps(height=bump_height, width=bump_width, density=bump_density, seed=int(seed), slope=slope)
