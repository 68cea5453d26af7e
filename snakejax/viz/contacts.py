"""Contact forces of recorded states, for pictures: where the worm touches and how hard.

The normal force of a penalty contact depends only on the state (the penetration depth and the
normal velocity, :mod:`snakejax.physics.contact`), so it is recomputed exactly from recorded
frames with the engine's own functions:

* **ground** — every contact point of every segment (:func:`~snakejax.physics.contact.point_forces`):
  world position, ground normal and ``f_n = max(0, k d − c v_n)``, touching where ``d > 0``;
  on relief the segments' peak probes (:func:`~snakejax.physics.relief.relief_points`) follow
  the corners along the point axis;
* **segment–segment** (bodies with self-collision) — every non-adjacent pair
  (:func:`~snakejax.physics.collision.separation`, :func:`~snakejax.physics.collision.contact`):
  the total normal force of the pair's contact points (``F·n``: friction is perpendicular to
  ``n``), the pair's normal ``n`` (from the lower-numbered segment to the other) and its centre
  of pressure: the point of the normal force's line of action nearest the midpoint of the two
  segments' centres (the line is exact; along ``n`` the point is put between the boxes).

A state's force is the one the next step applies (semi-implicit Euler evaluates forces at the
start of a step).  :func:`contact_forces` is pure ``jax.numpy`` (``jit`` it, e.g. with
``equinox.filter_jit``, for many frames).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from ..model.state import State
from ..model.system import System
from ..physics import algebra as al
from ..physics.collision import contact, separation, split_pairs
from ..physics.contact import point_forces
from ..physics.kinematics import Kinematics, contact_offsets, point_velocities
from ..physics.params import Params
from ..physics.relief import has_relief, relief_points


class Contacts(NamedTuple):
    """Contact forces of T recorded states (arrays, time last).

    Attributes:
        ground_pos: (3, nb, P, T) world positions of the segments' contact points (P counts
            the relief probes too, after the corners).
        ground_normal: (3, nb, P, T) unit ground normal under each point.
        ground_force: (nb, P, T) normal force on each point (force units, ≥ 0; 0 off contact).
        ground_touching: (nb, P, T) bool, the point is below the ground (``d > 0``).
        pair_pos: (3, n_pairs, T) the centre of pressure of each non-adjacent pair ``(i, j)``, in
            :func:`~snakejax.physics.collision.pairs` order (no pairs without self-collision).
        pair_normal: (3, n_pairs, T) unit normal from segment i to segment j.
        pair_force: (n_pairs, T) total normal force between the two segments (≥ 0).
        pair_touching: (n_pairs, T) bool, the two boxes overlap.
    """

    ground_pos: jnp.ndarray
    ground_normal: jnp.ndarray
    ground_force: jnp.ndarray
    ground_touching: jnp.ndarray
    pair_pos: jnp.ndarray
    pair_normal: jnp.ndarray
    pair_force: jnp.ndarray
    pair_touching: jnp.ndarray


def contact_forces(system: System, states: State) -> Contacts:
    """The ground and segment–segment normal forces of ``states`` (a :class:`State` of batch
    shape (T,), e.g. the frames of :func:`snakejax.engine.evaluate.evaluate_trajectory`)."""
    if len(states.batch_shape) != 1:
        raise ValueError(f"contact_forces takes states with one time axis, got batch shape {states.batch_shape}")
    prm = Params(system, 1)
    kin = Kinematics(prm, states)
    d = contact_offsets(prm, kin)
    pw = [kin.pst[a][:, None] + d[a] for a in range(3)]
    vw = point_velocities(prm, kin, d)
    h, n = prm.ground(pw[0], pw[1])
    depth = al.mul(al.sub(h, pw[2]), n[2])
    F, _ = point_forces(prm, h, n, depth, pw, vw, states.anchor)
    shape = jnp.shape(depth)
    n = [jnp.broadcast_to(jnp.asarray(c, depth.dtype), shape) for c in n]
    fn = al.dot(F, n)  # friction is tangential: F·n is the normal force
    T = int(states.batch_shape[0])
    ground = (jnp.stack(pw), jnp.stack(n), jnp.where(depth > 0, fn, 0.0), depth > 0)
    if has_relief(prm):  # the relief probes follow the corners: (K, nb, T) -> (nb, K, T)
        pos, nr, Fr, _, touching, _ = relief_points(prm, kin)
        like = touching.shape
        pos, nr = ([jnp.broadcast_to(jnp.asarray(c, depth.dtype), like) for c in v] for v in (pos, nr))
        probes = (jnp.stack(pos), jnp.stack(nr), jnp.where(touching, al.dot(Fr, nr), 0.0), touching)
        ground = tuple(jnp.concatenate([g, jnp.moveaxis(q, -3, -2)], axis=-2) for g, q in zip(ground, probes, strict=True))
    if prm.self_contact is None:
        z = jnp.zeros((3, 0, T), depth.dtype)
        return Contacts(*ground, z, z, z[0], jnp.zeros((0, T), bool))
    return Contacts(*ground, *_pair_forces(prm, kin))


def _pair_forces(prm: Params, kin: Kinematics):
    """(centre of pressure (3, n_pairs, T), normal (3, n_pairs, T), normal force (n_pairs, T),
    touching (n_pairs, T)) of every non-adjacent pair."""
    nb, h = prm.nb, 0.5 * prm.side
    like = kin.pst[0]

    def split(x):
        return split_pairs(jnp.broadcast_to(jnp.asarray(x, like.dtype), like.shape), nb)

    w_w = [al.dot(kin.Rst[a], kin.vst[:3]) for a in range(3)]
    v_w = [al.dot(kin.Rst[a], kin.vst[3:]) for a in range(3)]
    RA, RB = [[None] * 3 for _ in range(3)], [[None] * 3 for _ in range(3)]
    for a in range(3):
        for b in range(3):
            RA[a][b], RB[a][b] = split(kin.Rst[a][b])
    pA, pB = (list(x) for x in zip(*[split(x) for x in kin.pst], strict=True))
    wA, wB = (list(x) for x in zip(*[split(x) for x in w_w], strict=True))
    vA, vB = (list(x) for x in zip(*[split(x) for x in v_w], strict=True))
    A, B = (RA, pA, wA, vA), (RB, pB, wB, vB)
    sat = separation(h, A, B)
    depth, normal = sat[0], sat[1]
    k, c, _, eps = prm.self_contact
    # Without friction the pair's force is its normal force alone, so its moment about B's
    # centre, M = (x − p_B) × F, fixes the line of action x_⊥ = p_B + n × M / f_n.
    F, _, MB = contact(h, (k, c, 0.0, eps), A, B, sat)
    fn = al.dot(F, normal)
    safe = jnp.where(fn > 0, fn, 1.0)
    nxm = al.cross(normal, MB)
    half = al.dot(normal, al.vsub(pA, pB))  # n·(midpoint − p_B) = n·(p_A − p_B) / 2
    pos = [pB[a] + nxm[a] / safe + 0.5 * half * normal[a] for a in range(3)]
    touching = depth > 0
    return jnp.stack(pos), jnp.stack(normal), jnp.where(touching, fn, 0.0), touching
