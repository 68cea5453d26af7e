"""Pictures of the worm: side-view snapshots, centre-of-mass advance, GIF animation.

The side view is the sagittal x-z plane (a pitch-only worm bends in it); each cube is drawn
as the projection of its y = 0 cross-section, a square of the segment's side, over the
ground profile along y = 0.  The top view shows the x-y path of the centre of mass and the
final body over the terrain's height map (for worms that turn, and bumpy ground).
"""

from __future__ import annotations

import pathlib

import jax.numpy as jnp
import numpy as np

from ..model.state import State
from ..model.system import System
from ..physics.kinematics import forward_kinematics
from ..physics.quantities import center_of_mass


def _mpl():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "inline", "module://matplotlib_inline.backend_inline"):
        try:
            matplotlib.use("Agg")
        except Exception:  # pragma: no cover - backend already fixed by the user
            pass
    import matplotlib.pyplot as plt

    return plt


def segment_outlines(system: System, frames: State) -> np.ndarray:
    """Side-view outlines of every segment, shape (T, nb, 4, 2) as (x, z); ``frames`` is a
    :class:`State` whose batch axis is time (T,) (:func:`snakejax.model.state.frames`)."""
    a = system.spec.side / 2
    kin = forward_kinematics(system, frames)
    corners = ((-a, -a), (a, -a), (a, a), (-a, a))  # (x, z) in the body frame, y = 0
    out = []
    for cx, cz in corners:
        x = kin.pst[0] + kin.Rst[0][0] * cx + kin.Rst[0][2] * cz  # (nb, T)
        z = kin.pst[2] + kin.Rst[2][0] * cx + kin.Rst[2][2] * cz
        out.append(jnp.stack([x, z], -1))
    return np.transpose(np.asarray(jnp.stack(out)), (2, 1, 0, 3))


def com_track(system: System, frames: State) -> np.ndarray:
    """Whole-body centre of mass over time, shape (T, 3)."""
    return np.asarray(center_of_mass(system, frames)).T


def _ground(ax, system, xlim):
    xs = jnp.asarray(np.linspace(*xlim, 600), system.dtype)
    zs = np.asarray(jnp.broadcast_to(system.terrain.height(xs, jnp.zeros_like(xs)), xs.shape))
    xs = np.asarray(xs)
    ax.fill_between(xs, zs, zs.min() - 1.0, color="0.85", zorder=0)
    ax.plot(xs, zs, color="0.4", lw=1)


def _draw_worm(ax, outline, color, alpha=1.0):
    from matplotlib.patches import Polygon

    patches = []
    for poly in outline:
        p = Polygon(poly, closed=True, facecolor=color, edgecolor="k", lw=0.5, alpha=alpha)
        ax.add_patch(p)
        patches.append(p)
    return patches


PAUSE_COLOR = "0.88"
"""Face colour of the pause spans on time axes (marches are left white)."""


def shade_phases(ax, phases, legend: bool = True):
    """Shade the pauses of ``phases`` (:class:`~snakejax.task.phases.GaitPhases`) on a time
    axis in light grey, mark the end of the scored window, and put march / pause in the legend.

    Each pause is one ``axvspan`` (its ``gid`` is ``"pause"``, the window's end line's
    ``"window_end"``), drawn behind the data.  Returns the list of pause spans.
    """
    from matplotlib.patches import Patch

    spans = []
    for a, b in phases.pauses:
        spans.append(ax.axvspan(a, b, facecolor=PAUSE_COLOR, edgecolor="none", zorder=0, gid="pause"))
    handles = [Patch(facecolor="white", edgecolor="0.6", label="march"),
               Patch(facecolor=PAUSE_COLOR, edgecolor="0.6", label="pause")]
    if np.isfinite(phases.window_end):
        line = ax.axvline(phases.window_end, color="0.3", ls="--", lw=1, gid="window_end")
        handles.append(line)
        line.set_label("end of scored window")
    if legend:
        ax.legend(handles=handles + [h for h in ax.get_lines() if not h.get_label().startswith("_") and h not in handles],
                  loc="upper left", fontsize=7)
    return spans


def gait_figure(system: System, states, path=None, n_snapshots: int = 6, title: str | None = None, phases=None,
                outcome=None):
    """Side-view snapshots (stacked vertically, earliest on top) and COM advance vs time.

    ``states`` is a :class:`State` whose batch axis is time (the frames of
    :func:`snakejax.engine.evaluate.evaluate_trajectory`, or :func:`snakejax.model.state.frames`
    of a trajectory's records).  With ``phases`` (:class:`~snakejax.task.phases.GaitPhases`
    of the same rollout, e.g. from :func:`snakejax.viz.figures.scored_gait`) the advance panel
    shades the pauses (:func:`shade_phases`); with ``outcome`` (its
    :class:`~snakejax.task.objective.Outcome`) the panel's title gives the scored window's
    distance, time and score, rounded as in the figure's title.  Saves to ``path`` if given
    and returns the matplotlib figure.
    """
    plt = _mpl()
    outl = segment_outlines(system, states)
    com = com_track(system, states)
    t = np.asarray(states.time)
    T = len(t)
    idx = np.unique(np.linspace(0, T - 1, n_snapshots).round().astype(int))
    fig, (ax0, ax2, ax1) = plt.subplots(1, 3, figsize=(17, 4.5), gridspec_kw=dict(width_ratios=[1.6, 1.1, 1]))
    xlim = (outl[..., 0].min() - 1, outl[..., 0].max() + 1)
    cmap = plt.get_cmap("viridis")
    spacing = 2.5 * system.spec.side
    for r, k in enumerate(idx):
        off = (len(idx) - 1 - r) * spacing
        o = outl[k].copy()
        o[..., 1] += off
        _draw_worm(ax0, o, cmap(r / max(len(idx) - 1, 1)))
        ax0.plot([xlim[0], xlim[1]], [off - 0.5 * system.spec.side] * 2, color="0.7", lw=0.5)
    ax0.set_xlim(*xlim)
    ax0.set_ylim(-1.0, (len(idx) - 1) * spacing + 2.5)
    ax0.set_aspect("equal")
    ax0.set_xlabel("x (length units)")
    # Each row's time as its y tick label: outside the drawing, never on a worm.
    offsets = [(len(idx) - 1 - r) * spacing for r in range(len(idx))]
    ax0.set_yticks(offsets, [f"t = {t[k]:.2f} s" for k in idx], fontsize=8)
    ax0.set_title("side view, snapshots")
    top_view(ax2, system, states, com)
    ax1.plot(t, com[:, 0] - com[0, 0], color="C0", label="centre of mass")
    ax1.set_xlabel("time (s)")
    ax1.set_ylabel("centre-of-mass advance along x (length units)")
    ax1.grid(alpha=0.3)
    ax1.set_xlim(t[0], t[-1])
    if phases is not None:
        shade_phases(ax1, phases)
    if outcome is not None:
        # The scored numbers themselves: advance along the ground's uphill direction over
        # the measured cycles, their duration, and their ratio (the score, as in the title).
        d, T, score = float(outcome.distance), float(outcome.time), float(outcome.score)
        ax1.set_title(f"scored: {d:.2f} length units in {T:.2f} s = {score:.3f} units/s", fontsize=10)
    else:
        # Δx / Δt of the recorded frames.
        dx = com[-1, 0] - com[0, 0]
        ax1.set_title(f"Δx = {dx:.2f} length units in {t[-1] - t[0]:.1f} s")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def top_view(ax, system: System, states, com=None):
    """Draw the x-y path of the centre of mass over the terrain's height map, with the body's
    segment centres at the first and last frame."""
    com = com_track(system, states) if com is None else com
    kin = forward_kinematics(system, states)
    px, py = np.asarray(kin.pst[0]), np.asarray(kin.pst[1])  # (nb, T)
    lo = np.minimum(px.min(), com[:, 0].min()) - 1.5, np.minimum(py.min(), com[:, 1].min()) - 1.5
    hi = np.maximum(px.max(), com[:, 0].max()) + 1.5, np.maximum(py.max(), com[:, 1].max()) + 1.5
    half = max(hi[0] - lo[0], hi[1] - lo[1]) / 2
    cx, cy = (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2
    xs = np.linspace(cx - half, cx + half, 160)
    ys = np.linspace(cy - half, cy + half, 160)
    X, Y = np.meshgrid(xs, ys, indexing="xy")
    terrain = system.terrain
    shape = X.shape + tuple(terrain.batch_shape)
    Xj = jnp.asarray(np.broadcast_to(X.reshape(X.shape + (1,) * len(terrain.batch_shape)), shape), system.dtype)
    Yj = jnp.asarray(np.broadcast_to(Y.reshape(Y.shape + (1,) * len(terrain.batch_shape)), shape), system.dtype)
    H = np.asarray(jnp.broadcast_to(terrain.height(Xj, Yj), shape) - jnp.broadcast_to(terrain.base_height(Xj, Yj), shape))
    H = H.reshape(X.shape + (-1,))[..., 0]
    im = ax.imshow(H, origin="lower", extent=(xs[0], xs[-1], ys[0], ys[-1]), cmap="Greys", alpha=0.8)
    if np.ptp(H) > 0:
        ax.figure.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="relief (length)")
    ax.plot(com[:, 0], com[:, 1], color="C3", lw=1.5, label="centre of mass")
    ax.plot(px[:, 0], py[:, 0], "o-", color="0.5", ms=3, lw=1, label="body at start")
    ax.plot(px[:, -1], py[:, -1], "o-", color="C0", ms=3, lw=1, label="body at end")
    ax.set_aspect("equal")
    ax.set_xlabel("x (length units)")
    ax.set_ylabel("y (length units)")
    ax.set_title("top view")
    ax.legend(loc="upper left", fontsize=7)
    return ax


def save_gif(system: System, states, path, fps: int = 20, max_frames: int = 200) -> pathlib.Path:
    """Animate the side view of ``states`` into a GIF at ``path``.

    The axes, ground and labels are drawn once with matplotlib; each frame then only paints
    the segments' outlines onto a copy of that picture (Pillow), so 200 frames take well
    under a second.  The title states the playback speed: ``fps`` frames per second of
    frames ``Δt`` apart play at ``fps · Δt`` × real time.
    """
    from PIL import Image, ImageDraw

    plt = _mpl()
    if fps <= 0 or max_frames < 1:
        raise ValueError(f"fps and max_frames must be positive, got fps={fps!r}, max_frames={max_frames!r}")
    outl = segment_outlines(system, states)
    t = np.asarray(states.time)
    frames = np.unique(np.linspace(0, len(t) - 1, min(max_frames, len(t))).round().astype(int))
    step = float(np.median(np.diff(t[frames]))) if len(frames) > 1 else 0.0
    fig, ax = plt.subplots(figsize=(8, 3), dpi=100)
    xlim = (outl[..., 0].min() - 1, outl[..., 0].max() + 1)
    zlo, zhi = outl[..., 1].min() - 0.5, outl[..., 1].max() + 1.0
    _ground(ax, system, xlim)
    ax.set_xlim(*xlim)
    ax.set_ylim(zlo, zhi)
    ax.set_aspect("equal")
    ax.set_xlabel("x (length units)")
    ax.set_ylabel("z (length units)")
    speed = f", playback {fps * step:.2f}× real time" if step > 0 else ""
    ax.set_title(f"side view{speed}", fontsize=9)
    fig.tight_layout()
    fig.canvas.draw()
    width, height = fig.canvas.get_width_height()
    background = Image.frombuffer("RGBA", (width, height), bytes(fig.canvas.buffer_rgba())).convert("RGB")
    to_pixels = ax.transData.transform  # data (x, z) -> display (px from the bottom left)
    text_at = ax.transAxes.transform((0.01, 0.97))
    plt.close(fig)
    # A fixed palette: the background's own colours plus the worm's two (no per-frame quantisation).
    base = background.quantize(colors=254)
    palette = base.getpalette()[: 3 * 254]
    palette += [0] * (3 * 254 - len(palette)) + [255, 127, 14, 0, 0, 0]  # 254: C1 orange, 255: black
    base.putpalette(palette)
    images = []
    for k in frames:
        im = base.copy()
        draw = ImageDraw.Draw(im)
        for poly in outl[k]:
            px = to_pixels(poly)
            draw.polygon([(float(x), float(height - y)) for x, y in px], fill=254, outline=255)
        draw.text((float(text_at[0]), float(height - text_at[1])), f"t = {t[k]:.2f} s", fill=255)
        images.append(im)
    path = pathlib.Path(path)
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0,
                   optimize=False)
    return path
