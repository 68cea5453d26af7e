"""Progress of a run on stderr: a bar with the best score, throughput, elapsed time and ETA."""

from __future__ import annotations

import math
import sys
import time


def _clock(seconds: float) -> str:
    """``42 s``, ``3:07`` or ``1:02:09``."""
    seconds = max(0.0, float(seconds))
    if seconds < 60:
        return f"{seconds:.0f} s"
    m, sec = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


def _se(se) -> str:
    """`` ± 0.012`` for a finite standard error, else nothing."""
    return f" ± {se:.3f}" if se is not None and math.isfinite(se) else ""


class Progress:
    """What a person watching ``snakejax train`` reads on stderr: the compile, one line an
    iteration (best, speed, elapsed, ETA), the figures.  The ETA leaves out the first
    iteration of this process, which includes the compile."""

    def __init__(self, total: int, enabled: bool = True):
        self.total, self.enabled = total, enabled
        self.tty = sys.stderr.isatty()
        self.start = time.perf_counter()
        self.times: list[float] = []

    def say(self, text: str):
        if self.enabled:
            if self.tty and self.times:
                print(file=sys.stderr)
            print(text, file=sys.stderr, flush=True)

    def update(self, row: dict, elapsed: float, population: int):
        self.times.append(elapsed)
        if not self.enabled:
            return
        i = row["iteration"]
        width = 24
        done = int(width * i / self.total)
        bar = "#" * done + "-" * (width - done)
        steady = self.times[1:] or self.times
        eta = (self.total - i) * sum(steady) / len(steady)
        msg = (
            f"[{bar}] iter {i}/{self.total}  best {row['best_speed']:.4f}{_se(row.get('best_se'))} units/s  "
            f"{population / max(elapsed, 1e-9):.1f} evals/s  elapsed {_clock(time.perf_counter() - self.start)}  "
            f"ETA {_clock(eta)}"
        )
        print(("\r" if self.tty else "") + msg, end="" if self.tty else "\n", file=sys.stderr, flush=True)

    def close(self):
        if self.enabled and self.tty and self.times:
            print(file=sys.stderr)
        self.times = []
