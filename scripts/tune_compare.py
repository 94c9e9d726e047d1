"""Is Optuna's TPE worth it?  The gain tuner's search against simpler searches, same budget.

    python scripts/tune_compare.py [examples/arena-rectangle.toml] [--trials 24]
        [--search-starts 8] [--seeds 0,1] [--rate 50] [--margin 0.05] [--robot khepera4]

Every method gets the same number of evaluations of the same objective as the tuner
(:func:`mobius_formation.design.tune.tune`: the worst time to converge over the search start sets in
the sampled loop, subject to body clearance >= margin, no crossing, the robot's limits and
convergence within the horizon; the gain box of :func:`mobius_formation.design.tune.search_box`):

* ``tpe``: :func:`tune` itself (Optuna's multivariate TPE, multi-objective with constraints;
  its first trial is the scenario's own gains);
* ``random``: :func:`tune` with Optuna's random sampler (same first trial);
* ``scipy-de``: :func:`scipy.optimize.differential_evolution` (Sobol initialisation, no
  polishing, population and generations sized to the budget);
* ``scipy-direct``: :func:`scipy.optimize.direct` (deterministic; the seed does not matter).

The two scipy searches minimise one number: the worst time to converge when every constraint
holds, else ``2 T (1 + sum of the violations, each in units of its limit)`` (``T``: the
horizon), so a less infeasible point scores better.  Printed per method and seed: evaluations,
feasible ones, the best feasible worst-case time to converge on the search start sets (lower is
better; ``inf``: none feasible), its body clearance, and the CPU time.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))


def main(argv: list[str] | None = None) -> int:
    from scipy import optimize

    from mobius_formation.config.arena import arena_of
    from mobius_formation.config.robots import get_profile
    from mobius_formation.config.scenario import load_scenario
    from mobius_formation.design.tune import (
        StartSets,
        _violations,
        _with,
        evaluate,
        search_box,
        tune,
    )

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenario", nargs="?", default="examples/arena-rectangle.toml")
    ap.add_argument("--trials", type=int, default=24)
    ap.add_argument("--search-starts", type=int, default=8)
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--margin", type=float, default=0.05)
    ap.add_argument("--robot", default="khepera4")
    ap.add_argument("--horizon", type=float, default=None)
    a = ap.parse_args(argv)

    problem = load_scenario(a.scenario)
    profile = get_profile(a.robot)
    arena = arena_of(problem)
    horizon = problem.t_final if a.horizon is None else a.horizon
    geom = problem.geometry
    circle = (geom.fence_center, geom.fence_radius)
    box = search_box(problem, profile)
    names = list(box)
    lo = np.array([math.log(box[n][0]) if box[n][2] else box[n][0] for n in names])
    hi = np.array([math.log(box[n][1]) if box[n][2] else box[n][1] for n in names])
    limits = np.array(
        [a.margin, 1.0, profile.v_max, profile.omega_max, profile.wheel_speed_max, 1.0]
    )
    print(
        f"{a.scenario}: {problem.n} robots, {a.robot}, {a.rate:g} Hz, margin {a.margin:g} m, "
        f"horizon {horizon:g} s, {a.trials} evaluations on {a.search_starts} start sets",
        flush=True,
    )
    print(f"{'method':13s} {'seed':>4s} {'evals':>5s} {'feasible':>8s} "
          f"{'best worst-case ttc':>19s} {'its clearance':>13s} {'CPU':>7s}")  # fmt: skip

    for seed in [int(s) for s in a.seeds.split(",")]:
        starts = StartSets.parse(f"random:{a.search_starts}", problem.n, seed)
        for method in ("tpe", "random", "scipy-de", "scipy-direct"):
            if method == "scipy-direct" and seed != int(a.seeds.split(",")[0]):
                continue  # deterministic: once is enough
            c0 = time.process_time()
            rows: list[tuple[bool, float, float]] = []  # (feasible, worst ttc, clearance)
            if method in ("tpe", "random"):
                res = tune(
                    problem,
                    profile,
                    starts,
                    margin=a.margin,
                    rate_hz=a.rate,
                    horizon=horizon,
                    trials=a.trials,
                    search_starts=None,
                    seed=seed,
                    arena=arena,
                    sampler=method,
                )
                for _, r in res.trials.iterrows():
                    rows.append(
                        (
                            bool(r["feasible"]),
                            r["worst_time_to_converge"],
                            r["min_body_clearance_m"],
                        )
                    )
                cpu = time.process_time() - c0  # includes tune's final check on the set
            else:

                def score(xv: np.ndarray, starts=starts, rows=rows) -> float:
                    if len(rows) >= a.trials:  # the budget is spent: refuse more work
                        return math.inf
                    params = {
                        n: (math.exp(v) if box[n][2] else float(v))
                        for n, v in zip(names, xv, strict=True)
                    }
                    prob = _with(problem, params, circle).replace(t_final=horizon)
                    ev = evaluate(
                        prob,
                        profile,
                        starts,
                        rate_hz=a.rate,
                        horizon=horizon,
                        arena=arena,
                        abort_below=a.margin,
                    )
                    viol = np.maximum(np.array(_violations(ev, profile, a.margin)), 0.0)
                    feasible = not viol.any()
                    ttc = ev["worst_time_to_converge"]
                    rows.append((feasible, ttc, ev["min_body_clearance_m"]))
                    if feasible:
                        return ttc
                    return 2.0 * horizon * (1.0 + float(np.sum(viol / limits)))

                bounds = list(zip(lo, hi, strict=True))
                if method == "scipy-de":
                    pop = max(1, a.trials // (2 * len(names)))  # ~2 generations
                    optimize.differential_evolution(
                        score,
                        bounds,
                        popsize=pop,
                        maxiter=max(1, a.trials // (pop * len(names))),
                        polish=False,
                        init="sobol",
                        seed=seed,
                    )
                else:
                    optimize.direct(score, bounds, maxfun=a.trials)
                cpu = time.process_time() - c0
            feas = [(t, c) for ok, t, c in rows if ok]
            best = min(feas) if feas else (math.inf, math.nan)
            print(
                f"{method:13s} {seed:4d} {len(rows):5d} {len(feas):8d} {best[0]:17.2f} s "
                f"{best[1]:11.4f} m {cpu:6.0f} s",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
