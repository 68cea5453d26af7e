"""How reproducible is a score?  lee2009 and 15 copies with weights perturbed by 1e-6.

    python experiments/lee2009_sensitivity.py [--x64] [--dt 2e-3] [--eps 1e-6]

Prints one JSON line per (pause controller, slope): the unperturbed score and the mean,
standard deviation, min and max over the 16 candidates.  The march/pause rollouts are
chaotic over the 15-s window, so perturbations far below any optimizer's step size change
the score at the ±0.1 length/s level.
"""

from __future__ import annotations

import argparse
import json


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--x64", action="store_true")
    p.add_argument("--dt", type=float, default=None)
    p.add_argument("--eps", type=float, default=1e-6)
    args = p.parse_args()
    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import numpy as np

    from snakejax.control.controller import lee2009
    from snakejax.control.gait import GaitConfig
    from snakejax.engine.evaluate import DEFAULT_DT, evaluate
    from snakejax.task.objective import ObjectiveConfig

    dt = DEFAULT_DT if args.dt is None else args.dt
    rng = np.random.default_rng(0)
    th = np.repeat(lee2009()[None], 16, 0)
    th[1:, :27] = np.clip(th[1:, :27] + args.eps * rng.standard_normal((15, 27)), 0.0, 1.0)
    for pause in ("constant", "pd"):
        for slope in (0.0, 0.2):
            out = evaluate(th, config=ObjectiveConfig(gait=GaitConfig(pause=pause)), slope=slope, dt=dt)
            s = np.asarray(out.score)
            rec = dict(pause=pause, slope=slope, dt=dt, dtype=str(out.score.dtype), eps=args.eps, lee2009=float(s[0]))
            rec.update(mean=float(s.mean()), std=float(s.std()), min=float(s.min()), max=float(s.max()))
            rec.update(fell=int(np.sum(np.asarray(out.fell))), blew_up=int(np.sum(np.asarray(out.blew_up))))
            print(json.dumps({k: round(v, 4) if isinstance(v, float) and k != "eps" else v for k, v in rec.items()}))


if __name__ == "__main__":
    main()
