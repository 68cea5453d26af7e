"""Expected speed against budget: every search strategy × controller family, seeds, fresh re-scores.

    python experiments/expected_speed.py [--out results/expected_speed] [--quick]
        [--strategies restart,metropolis,cma-es,snes] [--families muscles,joints,wave]
        [--seeds 5] [--budget 20000] [--population 64] [--replicas 4] [--rescore 16]
        [--cases flat,slope]

What a user of ``snakejax train`` wants from a search is a controller that is fast *in
expectation*: the objective is chaotic (a nudge of 1e-6 moves one rollout's score by ±0.3), so
one rollout's score flatters the candidates a search selects.  This study runs
:class:`snakejax.train.Trainer` (the ``snakejax train`` loop: the expected-speed objective of
``--replicas`` copies with common nudges) for each strategy × family × seed and, at budgets
spaced by √10 from 10³ rollouts up to ``--budget``, re-scores the best-so-far on ``--rescore``
*fresh* nudged copies the search never saw (:meth:`Trainer.rescore`): the curve is the expected
speed a user would get for that budget.

A budget is counted in **rollouts** (one candidate scored once on one terrain: 7,500 steps of
2 ms for the original's 15-s objective); a candidate of R copies on S training slopes costs R·S
rollouts.  Cases:

* ``flat`` — trained and re-scored on flat ground;
* ``slope`` — trained on the slope mix 0, 0.1, 0.2 (mean), re-scored at slope 0.2 (the
  original's worst case, where its gait went backwards).

Writes into ``--out`` (resumable: finished runs are read back, not redone):
``expected_speed.csv`` (one row per case × strategy × family × seed × budget: rollouts,
simulated steps, the search's own best score, the fresh re-score's mean/std/se, nominal, wall
time), ``expected_speed_summary.csv`` (per case × strategy × family × budget: the mean over
seeds of the re-scored expected speed, its standard error over seeds, min and max),
``expected_speed.png`` (the curves with ±1 s.e. bands) and ``summary.json``.  ``--quick`` runs a
tiny version (short objective, 2 strategies, 2 families, 2 seeds, a few hundred rollouts) that
exercises every output.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import common  # noqa: E402

ROWS = ("case", "strategy", "family", "seed", "budget", "rollouts", "sim_steps", "iterations", "search_best",
        "expected", "expected_std", "expected_se", "nominal", "valid_copies", "wall_time")
SUMMARY = ("case", "strategy", "family", "budget", "runs", "expected_mean", "expected_se", "expected_min",
           "expected_max", "nominal_mean", "search_best_mean")
CASES = {"flat": dict(slope=0.0, extra_slopes=(), target=0.0),
         "slope": dict(slope=0.0, extra_slopes=(0.1, 0.2), target=0.2)}


def budgets(max_budget: float, first: float = 1e3) -> list[int]:
    """Budgets in rollouts, spaced by √10 from ``first`` to ``max_budget`` (included)."""
    if not (math.isfinite(max_budget) and max_budget >= 1):
        raise SystemExit(f"--budget must be a positive number of rollouts, got {max_budget!r}")
    out, b = [], min(first, max_budget)
    while b < max_budget * (1 - 1e-9):
        out.append(int(round(b)))
        b *= math.sqrt(10)
    return out + [int(round(max_budget))]


def run_one(case: str, strategy: str, family: str, seed: int, args, timing) -> list[dict]:
    """One search, re-scored at every budget it crosses; returns its rows."""
    import dataclasses

    from snakejax.train import TrainConfig, Trainer

    c = CASES[case]
    cfg = TrainConfig(strategy=strategy, family=family, seed=seed, population=args.population,
                      iterations=10**9, replicas=args.replicas, rescore=args.rescore, slope=c["slope"],
                      extra_slopes=c["extra_slopes"], dt=args.dt, body=args.body, **timing)
    trainer = Trainer(cfg)
    # the re-score runs on the target terrain alone (flat, or slope 0.2)
    judge = Trainer(dataclasses.replace(cfg, slope=c["target"], extra_slopes=()))
    per_candidate = cfg.replicas * len(cfg.slopes)
    state, rows, t0 = trainer.init_state(), [], time.perf_counter()
    todo = budgets(args.budget, args.first_budget)
    while todo:
        state, _ = trainer.iterate(state)
        rollouts = int(state.evaluations) * per_candidate
        while todo and rollouts >= todo[0]:
            best = np.clip(np.asarray(state.best_params, np.float64), *trainer.layout.bounds())
            r = judge.rescore(best)
            rows.append(dict(case=case, strategy=strategy, family=family, seed=seed, budget=todo.pop(0),
                             rollouts=rollouts, sim_steps=rollouts * trainer.n_steps,
                             iterations=int(state.iteration), search_best=float(state.best_score),
                             expected=r["mean"], expected_std=r["std"], expected_se=r["se"], nominal=r["nominal"],
                             valid_copies=r["valid_copies"], wall_time=time.perf_counter() - t0))
    return rows


def summarize(rows: list[dict]) -> list[dict]:
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["case"], r["strategy"], r["family"], int(r["budget"])), []).append(r)
    out = []
    for (case, strategy, family, budget), rs in sorted(groups.items()):
        e = np.array([common.num(r["expected"]) for r in rs])
        e = e[np.isfinite(e)]
        out.append(dict(case=case, strategy=strategy, family=family, budget=budget, runs=len(rs),
                        expected_mean=float(e.mean()) if e.size else math.nan,
                        expected_se=float(e.std(ddof=1) / math.sqrt(e.size)) if e.size > 1 else math.nan,
                        expected_min=float(e.min()) if e.size else math.nan,
                        expected_max=float(e.max()) if e.size else math.nan,
                        nominal_mean=float(np.nanmean([common.num(r["nominal"]) for r in rs])),
                        search_best_mean=float(np.nanmean([common.num(r["search_best"]) for r in rs]))))
    return out


def plot(summary: list[dict], path):
    import matplotlib.pyplot as plt

    cases = sorted({s["case"] for s in summary}, key=list(CASES).index)
    fig, axes = plt.subplots(1, len(cases), figsize=(6.4 * len(cases), 4.4), squeeze=False)
    styles = {"muscles": "-", "joints": "--", "wave": ":"}
    colours = {"restart": "C0", "metropolis": "C1", "cma-es": "C2", "snes": "C3"}
    for ax, case in zip(axes[0], cases, strict=True):
        for key in sorted({(s["strategy"], s["family"]) for s in summary if s["case"] == case}):
            rs = sorted((s for s in summary if s["case"] == case and (s["strategy"], s["family"]) == key),
                        key=lambda s: s["budget"])
            b = np.array([s["budget"] for s in rs], float)
            m = np.array([s["expected_mean"] for s in rs], float)
            se = np.nan_to_num(np.array([s["expected_se"] for s in rs], float))
            ax.plot(b, m, styles.get(key[1], "-"), color=colours.get(key[0], "k"), marker="o", ms=3,
                    label=f"{key[0]}, {key[1]}")
            ax.fill_between(b, m - se, m + se, color=colours.get(key[0], "k"), alpha=0.12)
        ax.axhline(0.52, color="grey", lw=0.8, ls="-.", label="original's one draw (0.52)")
        ax.set_xscale("log")
        ax.set_xlabel("budget (rollouts of the 15-s objective)")
        ax.set_ylabel("expected speed, fresh re-score (length units/s)")
        ax.set_title("flat ground" if case == "flat" else "slope 0.2 (trained on slopes 0, 0.1, 0.2)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return fig


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/expected_speed", help="output folder (default results/expected_speed)")
    p.add_argument("--quick", action="store_true", help="a tiny version that exercises every output")
    p.add_argument("--strategies", default=None, help="comma-separated (default restart,metropolis,cma-es,snes)")
    p.add_argument("--families", default=None, help="comma-separated (default muscles,joints,wave)")
    p.add_argument("--cases", default=None, help="comma-separated: flat, slope (default both)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per strategy x family (default 5)")
    p.add_argument("--budget", type=float, default=None, help="largest budget in rollouts (default 20000)")
    p.add_argument("--first-budget", type=float, default=None, help="smallest budget in rollouts (default 1000)")
    p.add_argument("--population", type=int, default=64, help="candidates per iteration (default 64)")
    p.add_argument("--body", choices=("solid", "permeable"), default="permeable",
                   help="the worm's body (default permeable: the study's data were measured on it)")
    p.add_argument("--dt", type=float, default=None,
                   help="simulation step in s (default: snakejax's, 0.5 ms; docs/data/expected_speed/ used 0.002)")
    p.add_argument("--replicas", type=int, default=4, help="copies per candidate in the search (default 4)")
    p.add_argument("--rescore", type=int, default=16, help="fresh nudged copies per re-score (default 16)")
    args = p.parse_args(argv)
    q = args.quick
    strategies = (args.strategies or ("restart,cma-es" if q else "restart,metropolis,cma-es,snes")).split(",")
    families = (args.families or ("muscles,wave" if q else "muscles,joints,wave")).split(",")
    cases = (args.cases or "flat,slope").split(",")
    from snakejax import DEFAULT_DT
    from snakejax.search.anneal import ALL_STRATEGIES
    from snakejax.train import FAMILIES

    args.dt = DEFAULT_DT if args.dt is None else args.dt

    for name, given, known in (("--strategies", strategies, ALL_STRATEGIES), ("--families", families, FAMILIES),
                               ("--cases", cases, tuple(CASES))):
        bad = [x for x in given if x not in known]
        if bad:
            raise SystemExit(f"{name}: unknown {bad[0]!r} (choose from {', '.join(known)})")
    seeds = args.seeds if args.seeds is not None else (2 if q else 5)
    args.budget = args.budget if args.budget is not None else (400 if q else 20000)
    args.first_budget = args.first_budget if args.first_budget is not None else (100 if q else 1000)
    if q:
        args.population, args.replicas, args.rescore = 8, 2, 3
    if seeds < 1 or args.population < 4 or args.replicas < 1 or args.rescore < 2:
        raise SystemExit("--seeds must be >= 1, --population >= 4, --replicas >= 1, --rescore >= 2")
    common.setup_jax()
    timing = common.QUICK_TIMING if q else common.FULL_TIMING
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows_path = out / "expected_speed.csv"
    common.repair_csv(rows_path, ROWS)
    rows = common.read_csv(rows_path)
    done = {(r["case"], r["strategy"], r["family"], int(r["seed"])) for r in rows}
    t_start = time.perf_counter()
    for case in cases:
        for family in families:
            for strategy in strategies:
                for seed in range(seeds):
                    if (case, strategy, family, seed) in done:
                        continue
                    new = run_one(case, strategy, family, seed, args, timing)
                    common.append_csv(new, rows_path, ROWS)
                    rows += new
                    last = new[-1]
                    print(f"{case:5s} {strategy:10s} {family:7s} seed {seed}: expected {last['expected']:+.3f} "
                          f"± {last['expected_se']:.3f} after {last['rollouts']} rollouts "
                          f"({last['wall_time']:.0f} s)", flush=True)
    keep = {(c, s, f) for c in cases for s in strategies for f in families}
    rows = [r for r in common.read_csv(rows_path) if (r["case"], r["strategy"], r["family"]) in keep]
    summary = summarize(rows)
    common.write_csv(summary, out / "expected_speed_summary.csv", SUMMARY)
    import matplotlib.pyplot as plt

    plt.close(plot(summary, out / "expected_speed.png"))
    info = dict(mode="quick" if q else "full", strategies=strategies, families=families, cases=cases, seeds=seeds,
                budgets=budgets(args.budget, args.first_budget), population=args.population,
                replicas=args.replicas, rescore=args.rescore, timing=timing, dt=args.dt,
                wall_time_this_call=time.perf_counter() - t_start)
    (out / "summary.json").write_text(json.dumps(info, indent=2) + "\n")
    print(f"wrote expected_speed.csv, expected_speed_summary.csv, expected_speed.png, summary.json to {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
