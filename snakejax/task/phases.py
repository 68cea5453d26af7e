"""The march/pause phases of a recorded rollout: which steps marched, when each cycle began and
when the scored window ended (:func:`gait_phases`), replayed from the states with the
objective's own gait rules, for pictures and audits.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..model.state import State
from .objective import ObjectiveConfig


@dataclasses.dataclass(frozen=True)
class GaitPhases:
    """The march/pause phases of one recorded rollout (:func:`gait_phases`).

    Attributes:
        time: (n + 1,) the recorded step times (s), ``time[i]`` the start of step i.
        marching: (n,) bool, step i (from ``time[i]`` to ``time[i + 1]``) applied the march
            torque; False where the pause controller acted (also after the scored window,
            where the worm holds the pause).
        window_end: time at which the ``n_cycles``-th cycle ended (s), i.e. the end of the
            scored window (``time[0] + Outcome.time``); NaN if it never ended.
        pause_bend: largest ``|q_j|`` at the end of a pause within the window (rad), as
            :attr:`Outcome.pause_bend`.
    """

    time: np.ndarray
    marching: np.ndarray
    window_end: float
    pause_bend: float

    def _runs(self, flag: bool) -> list[tuple[float, float]]:
        m = np.asarray(self.marching) == flag
        edges = np.flatnonzero(np.diff(np.concatenate([[False], m, [False]]).astype(np.int8)))
        return [(float(self.time[a]), float(self.time[b])) for a, b in zip(edges[::2], edges[1::2], strict=True)]

    @property
    def pauses(self) -> list[tuple[float, float]]:
        """``(start, end)`` times (s) of every pause, in order (the last one runs to the end
        of the record: after the scored window the worm holds the pause)."""
        return self._runs(False)

    @property
    def marches(self) -> list[tuple[float, float]]:
        """``(start, end)`` times (s) of every march, in order."""
        return self._runs(True)


def gait_phases(config: ObjectiveConfig, states: State) -> GaitPhases:
    """Replay the gait's phase clock on the states of a rollout recorded at **every step**.

    ``states`` is a :class:`State` whose batch axis is time, ``(n + 1,)``: the initial state and
    the state after each of n steps (``evaluate_trajectory(..., frame_dt=dt)``).  The switching
    decisions of :class:`~snakejax.control.gait.MarchPause` and :class:`ObjectiveMonitor` depend
    only on the step's start time and ``q``, ``q̇``, so they are repeated here exactly (in the
    states' own precision): a march ends once ``t − start ≥ march_time``, a pause at the first
    step where the body is straight and still or once ``t − start ≥ max_pause`` (hard
    switching), or on the fixed schedule (smooth switching); after ``n_cycles`` cycles the
    worm holds the pause.  The replayed window end equals ``time[0] + Outcome.time`` bit for bit.
    """
    gait = config.gait
    t = np.asarray(states.time)
    q = np.asarray(states.q)
    qd = np.asarray(states.qd)
    if t.ndim != 1 or len(t) < 2:
        raise ValueError(f"gait_phases needs states with one time axis of at least 2 records, got {t.shape}")
    if len(t) > 2 and not np.all(np.diff(t) > 0):
        raise ValueError("gait_phases needs the states in time order")
    f = t.dtype.type
    march, max_pause, tol, still = (f(x) for x in (gait.march_time, gait.max_pause, gait.straight_tol, gait.still_tol))
    n = len(t) - 1
    flags = np.zeros(n, bool)
    bend = f(0.0)
    end = float("nan")
    qmax = np.abs(q).max(axis=0)
    qdmax = np.abs(qd).max(axis=0)
    if gait.switching == "smooth":
        cycle = f(gait.march_time + gait.max_pause)
        cycles_prev = 0
        for i in range(n):
            rel = t[i] - t[0]
            cyc = np.floor(rel / cycle)
            local = rel - cyc * cycle
            cyc = int(cyc)
            if cyc > cycles_prev and np.isnan(end):
                bend = max(bend, qmax[i])
            cycles_prev = cyc
            if cyc >= config.n_cycles and np.isnan(end):
                end = float(t[i])
            flags[i] = bool(local < march) and np.isnan(end)
        return GaitPhases(t, flags, end, float(bend))
    marching, start, cycles = True, t[0], 0
    for i in range(n):
        elapsed = t[i] - start
        if marching:
            switch = bool(elapsed >= march)
        else:
            switch = bool(elapsed >= max_pause) or bool((qmax[i] < tol) & (qdmax[i] < still))
        if switch:
            if not marching and np.isnan(end):
                cycles += 1
                bend = max(bend, qmax[i])
            marching = not marching
            start = t[i]
        if cycles >= config.n_cycles and np.isnan(end):
            end = float(t[i])
        flags[i] = marching and np.isnan(end)
    return GaitPhases(t, flags, end, float(bend))
