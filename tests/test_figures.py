"""The gait figures shade the pauses of the very rollout that was scored, and say its numbers."""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from snakejax.control.controller import ControllerLayout, lee2009
from snakejax.control.gait import GaitConfig
from snakejax.model.spec import WormSpec
from snakejax.task.objective import ObjectiveConfig
from snakejax.task.phases import GaitPhases, gait_phases
from snakejax.viz.figures import scored_gait
from snakejax.viz.render import PAUSE_COLOR, gait_figure

# Short marches and pauses: three cycles in at most 3 s of simulated time.  (No number in
# it is 0.5 or 1: those stay literals in the kernel, so this shares the build of the other
# short configurations, see snakejax.kernel.codegen.Lowering.const.)
OBJECTIVE = ObjectiveConfig(gait=GaitConfig(march_time=0.6, max_pause=0.4), n_cycles=3)


@pytest.fixture(scope="module")
def rollout():
    return scored_gait(lee2009(), ControllerLayout(), WormSpec(), OBJECTIVE, frame_dt=0.04)


def test_replayed_phases_match_the_scored_outcome(rollout):
    """The phase replay ends the window exactly where the monitor did (bit for bit) and finds
    the same end-of-pause bend: it is the gait's own clock, not an approximation."""
    ph, out = rollout.phases, rollout.outcome
    assert ph.window_end - ph.time[0] == float(out.time)
    assert ph.pause_bend == pytest.approx(float(out.pause_bend), abs=0.0)
    pauses = [p for p in ph.pauses if p[0] < ph.window_end]
    marches = ph.marches
    assert len(marches) == OBJECTIVE.n_cycles and len(pauses) == OBJECTIVE.n_cycles
    dt = float(np.median(np.diff(ph.time)))
    for a, b in marches:  # every march lasts march_time, to the step
        assert b - a == pytest.approx(OBJECTIVE.gait.march_time, abs=1.5 * dt)
    for a, b in pauses[:-1]:  # a pause ends when straight and still, or on the timer
        assert 0 < b - a <= OBJECTIVE.gait.max_pause + 1.5 * dt
    assert pauses[-1][0] == pytest.approx(ph.window_end - 0.0, abs=OBJECTIVE.gait.max_pause + 1.5 * dt)


def test_gait_figure_shades_the_rollouts_pauses(rollout):
    system, out, states, _, ph = rollout
    title = f"score {float(out.score):.3f} units/s"
    fig = gait_figure(system, states, n_snapshots=4, title=title, phases=ph, outcome=out)
    ax = fig.axes[-1]  # the advance-vs-time panel
    assert ax.get_xlabel() == "time (s)"
    spans = [p for p in ax.patches if p.get_gid() == "pause"]
    assert len(spans) == len(ph.pauses) >= OBJECTIVE.n_cycles
    got = []
    for p in spans:
        x0, x1 = p.get_x(), p.get_x() + p.get_width()  # axvspan is a Rectangle (matplotlib >= 3.9)
        got.append((x0, x1))
        assert matplotlib.colors.same_color(p.get_facecolor(), PAUSE_COLOR)
    np.testing.assert_allclose(got, ph.pauses, rtol=0, atol=1e-9)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "march" in labels and "pause" in labels
    assert [ln.get_xdata()[0] for ln in ax.get_lines() if ln.get_gid() == "window_end"] == [ph.window_end]
    # One rounded score everywhere: the suptitle and the panel give the same number.
    score = f"{float(out.score):.3f}"
    assert score in fig._suptitle.get_text() and score in ax.get_title()
    matplotlib.pyplot.close(fig)


def test_gait_phases_hard_switching_by_hand():
    """A pause ends at the first straight-and-still step, or on the timer."""

    class S:  # the fields gait_phases reads
        pass

    dt = np.float32(0.125)  # exact in binary: no rounding in t − start
    n = 40
    s = S()
    s.time = (np.arange(n + 1) * dt).astype(np.float32)
    s.q = np.full((2, n + 1), 0.5, np.float32)
    s.qd = np.zeros((2, n + 1), np.float32)
    s.q[:, 13:] = 0.0  # straight from t = 1.3 s on
    cfg = ObjectiveConfig(gait=GaitConfig(march_time=1.0, max_pause=1.0), n_cycles=2)
    ph = gait_phases(cfg, s)
    assert isinstance(ph, GaitPhases)
    m = ph.marches
    # march [0, 1); pause [1, 1.625) ends early (straight at step 13); march [1.625, 2.625);
    # the pause from 2.625 ends at its first step (2.75: still straight), which closes the
    # second cycle; then the worm holds the pause to the end of the record.
    assert m == [(0.0, 1.0), (1.625, 2.625)]
    assert ph.pauses == [(1.0, 1.625), (2.625, 5.0)]
    assert ph.window_end == 2.75
    assert ph.pause_bend == pytest.approx(0.0)
