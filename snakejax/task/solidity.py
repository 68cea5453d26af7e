"""Is the worm solid?  An audit of recorded frames, independent of the engine's collision code.

Two measures per frame, in numpy:

* **Overlap**: the penetration depth of every pair of non-adjacent segments, by brute-force
  separating axes: the 8 vertices of each cube are projected on each of the 15 candidate axes
  (3 + 3 face normals, 9 edge cross products; parallel edges skipped) and the overlap of the
  two projected intervals is taken; the depth is the smallest overlap, 0 if any is negative.
  It shares no geometry with :mod:`snakejax.physics.collision` (which uses closed-form support
  radii), only the order of the pairs.  Reported in side lengths.
* **Stop excess**: how far each joint is past its limit (degrees).

:func:`audit` summarises a rollout's frames: the fraction of frames with an overlap deeper
than ``overlap_tol`` side lengths, the deepest overlap, the largest stop excess and the
fraction of frames with a joint on or past its stop.
"""

from __future__ import annotations

import itertools

import numpy as np

OVERLAP_TOL = 0.05
"""Overlap (side lengths) beyond which two segments count as passing through each other."""
STOP_TOL_DEG = 2.0
"""Stop excess (degrees) beyond which a joint counts as past its stop."""

_SIGNS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))  # (8, 3)


def box_vertices(R: np.ndarray, p: np.ndarray, side: float) -> np.ndarray:
    """The 8 world vertices (..., 8, 3) of cubes with rotations ``R`` (..., 3, 3) (body →
    world) and centres ``p`` (..., 3)."""
    local = 0.5 * side * _SIGNS  # (8, 3)
    return p[..., None, :] + np.einsum("...ab,vb->...va", R, local)


def overlap_depth(RA, pA, RB, pB, side: float) -> np.ndarray:
    """Penetration depth (length units, ≥ 0) of cube pairs, shapes (..., 3, 3) and (..., 3)."""
    RA, pA, RB, pB = (np.asarray(x, float) for x in (RA, pA, RB, pB))
    va, vb = box_vertices(RA, pA, side), box_vertices(RB, pB, side)
    axes = [RA[..., :, i] for i in range(3)] + [RB[..., :, j] for j in range(3)]
    axes += [np.cross(RA[..., :, i], RB[..., :, j]) for i in range(3) for j in range(3)]
    depth = np.full(np.shape(pA)[:-1], np.inf)
    for L in axes:
        norm = np.linalg.norm(L, axis=-1)
        ok = norm > 1e-3
        Lu = L / np.where(ok, norm, 1.0)[..., None]
        pa = np.einsum("...va,...a->...v", va, Lu)
        pb = np.einsum("...va,...a->...v", vb, Lu)
        ov = np.minimum(pa.max(-1), pb.max(-1)) - np.maximum(pa.min(-1), pb.min(-1))
        depth = np.where(ok, np.minimum(depth, ov), depth)
    return np.maximum(depth, 0.0)


def segment_poses(system, states):
    """World rotations (T, nb, 3, 3) and centres (T, nb, 3) of every segment in ``states``
    (a :class:`~snakejax.model.state.State` whose batch axis is time, shape (T,))."""
    from ..physics.kinematics import forward_kinematics

    kin = forward_kinematics(system, states)
    R = np.moveaxis(np.asarray([[kin.Rst[a][b] for b in range(3)] for a in range(3)], float), (0, 1), (-2, -1))
    p = np.moveaxis(np.asarray(kin.pst, float), 0, -1)  # (nb, T, 3)
    return np.swapaxes(R, 0, 1), np.swapaxes(p, 0, 1)


def pair_overlaps(R: np.ndarray, p: np.ndarray, side: float) -> np.ndarray:
    """Overlap depth (side lengths) of every non-adjacent pair: (T, n_pairs) from poses
    (T, nb, 3, 3) and (T, nb, 3); pairs ordered as :func:`snakejax.physics.collision.pairs`."""
    from ..physics.collision import pairs as engine_pairs

    pairs = engine_pairs(p.shape[1])
    if not pairs:
        return np.zeros(p.shape[:1] + (0,))
    i, j = (np.array(x) for x in zip(*pairs, strict=True))
    return overlap_depth(R[:, i], p[:, i], R[:, j], p[:, j], side) / side


def audit(system, states, overlap_tol: float = OVERLAP_TOL, stop_tol_deg: float = STOP_TOL_DEG) -> dict:
    """Solidity of a rollout's frames (``states``: batch axis = time).

    Returns a dict: ``frames``; ``overlap_frames`` (fraction of frames with a pair deeper than
    ``overlap_tol`` side lengths), ``max_overlap`` (side lengths); ``max_stop_excess_deg``
    (largest angle past a stop), ``stop_frames`` (fraction of frames with a joint past its stop
    by more than ``stop_tol_deg``), ``on_stop_frames`` (fraction with a joint at or past it);
    ``solid``: no overlap beyond ``overlap_tol`` and no stop excess beyond ``stop_tol_deg``.
    """
    side = float(system.spec.side)
    R, p = segment_poses(system, states)
    ov = pair_overlaps(R, p, side)
    q = np.asarray(states.q, float)  # (nj, T)
    hi = np.asarray(system.joint_upper, float)[:, None]
    lo = np.asarray(system.joint_lower, float)[:, None]
    excess = np.degrees(np.maximum(np.maximum(q - hi, lo - q), 0.0))  # (nj, T)
    on_stop = np.any((q >= hi - 1e-9) | (q <= lo + 1e-9), axis=0)
    deep = ov.max(axis=1) if ov.size else np.zeros(q.shape[1])
    out = {
        "frames": int(q.shape[1]),
        "overlap_frames": float(np.mean(deep > overlap_tol)),
        "max_overlap": float(deep.max(initial=0.0)),
        "max_stop_excess_deg": float(excess.max(initial=0.0)),
        "stop_frames": float(np.mean(excess.max(axis=0) > stop_tol_deg)),
        "on_stop_frames": float(np.mean(on_stop)),
    }
    out["solid"] = bool(out["max_overlap"] <= overlap_tol and out["max_stop_excess_deg"] <= stop_tol_deg)
    return out
