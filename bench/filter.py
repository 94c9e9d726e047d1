"""``python -m bench filter [--quick] [--timing-only]``: the QP safety filter against the grid
search it replaced (``--timing-only``: part 1 alone).

1. Filter time per tick for ``N`` = 4, 10, 20, 50 Kheperas: the sampled loop
   (:func:`~mobius_formation.robot.preflight.preflight`: ``ControlLoop`` + simulated plant) runs
   a ring of ``N`` robots from random feasible states (paper-experiment geometry and gains) with
   the QP filter; every call of ``filter_commands`` is timed, and the grid-search filter of the
   previous release (:mod:`bench._grid_filter_baseline`, a copy kept for this baseline only) is
   timed on the very same inputs in the same run.  Median and p99 over all ticks and over the
   ticks where the QP was solved.  The grid search keeps no robot-robot distance, so it does
   less work: it is the cost baseline, not an equivalent.
2. Convergence with and without the filter, side by side (pre-flight loop, 50 Hz, Khepera IV):
   paper-experiment (100 s) and gentle-balancing (a balancing scenario that converges by
   ~470 s in continuous time).  Convergence time as the sampled engine defines it
   (:func:`~mobius_formation.sim.sampled.convergence_time`: orbit error <= 5 % of ``r_d`` and
   ``||q| - target| <= 0.01`` from then on), NaN if not converged (or crossed) by the end.

The section is written into bench/RESULTS.md (numbers live there only).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from bench._common import Report, header, load_average, machine

SECTION = (
    "## Safety filter: one QP (closed-form Jacobians, steering rows) vs the grid search "
    "(`python -m bench filter`)"
)


def spaced_start(geometry, gains, n: int, seed: int, separation: float, profile, margin=0.01):
    """A random feasible start whose robots are apart: candidates drawn by
    :func:`~mobius_formation.model.problem.random_feasible_state` (inside the paper's feasible
    set), kept greedily when every pair distance is >= ``separation + margin`` [m] and the body
    is >= ``margin`` inside the fence.  Raises ``ValueError`` if ``n`` robots do not fit."""
    from mobius_formation.model.problem import InitialState, random_feasible_state

    c = random_feasible_state(geometry, gains, 60 * n, seed=seed)
    p = c.x + 1j * c.y
    clear = geometry.fence_clearance(p) - profile.radius_m
    keep: list[int] = []
    for k in range(p.size):
        if clear[k] < margin:
            continue
        if keep and np.abs(p[keep] - p[k]).min() < separation + margin:
            continue
        keep.append(k)
        if len(keep) == n:
            break
    if len(keep) < n:
        raise ValueError(f"spaced_start: only {len(keep)} of {n} robots fit (seed {seed})")
    k = np.array(keep)
    return InitialState(c.x[k], c.y[k], c.v[k], c.theta[k])


def roomy(base, n: int, floor: float, spacing_factor: float = 2.0):
    """``base`` scaled about its orbit centre so that ``n`` robots fit on the orbit at
    ``spacing_factor * floor`` [m] of arc apart: lengths times ``lam = max(1, n *
    spacing_factor * floor / (2 pi r_d))``, ``s_d`` and ``delta_S`` divided by ``lam`` (the
    normalised frame is lengths / ``r_d``, so the physical speeds stay the scenario's).  At
    ``lam = 1`` it is ``base``.  Returns ``(problem, lam)``."""
    import dataclasses

    from mobius_formation.model.geometry import Geometry

    g = base.geometry
    lam = max(1.0, n * spacing_factor * floor / (2 * np.pi * g.orbit_radius))
    if lam == 1.0:
        return base, lam
    c = g.orbit_center
    g2 = Geometry.from_circles(
        c, lam * g.orbit_radius, c + lam * (g.fence_center - c), lam * g.fence_radius,
        g.root, g.direction,
    )  # fmt: skip
    k = base.gains
    gains = dataclasses.replace(k, s_d=k.s_d / lam, delta_S=k.delta_S / lam)
    return base.replace(geometry=g2, gains=gains), lam


def _q(a, p):
    return float(np.percentile(a, p)) * 1e3 if len(a) else float("nan")


def timing(sizes, ticks: int, out, starts=("spaced", "roomy", "crowded")) -> None:
    """Time the QP filter and the grid baseline on the same per-tick inputs."""
    import mobius_formation.robot.loop as loop_mod
    from bench._grid_filter_baseline import GridSafetyFilter, grid_filter_commands
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.config.scenario import load_scenario
    from mobius_formation.model.graphs import ring
    from mobius_formation.model.problem import random_feasible_state
    from mobius_formation.robot.preflight import preflight
    from mobius_formation.sim.safety_filter import SafetyFilter, filter_commands

    base = load_scenario("paper-experiment")
    grid = GridSafetyFilter()
    # warm-up outside timing: the first QP imports daqp, the first call of the compiled tick
    # loads (or compiles) its numba kernels
    from mobius_formation.model.control import Controller

    ctrl0 = Controller(base.geometry, base.gains, base.graph)
    for _ in range(3):
        filter_commands(SafetyFilter(), ctrl0, KHEPERA4, [-0.1, 0.1], [-1.0, -1.0],
                        [0.0, np.pi], [0.5, 0.5], [0.0, 0.0], 0.02)  # fmt: skip
        grid_filter_commands(grid, ctrl0, KHEPERA4, np.array([1.9]), np.array([0.0]),
                             np.array([0.0]), np.array([0.5]), np.array([0.0]), 0.02)  # fmt: skip
    out(
        f"\nfilter time per tick [ms], {ticks} ticks at 50 Hz from random feasible states "
        "(ring, paper-experiment gains, seed = N; 'spaced': robots >= 2 radius + 0.03 m apart "
        "and inside the fence (bench.filter.spaced_start); 'roomy': the same on the arena "
        "scaled so that N robots fit on the orbit 2 x that floor apart (bench.filter.roomy: "
        "only where the paper's 1 m orbit is too short, which at the 0.16 m floor holds at most "
        "39 robots; speeds kept); 'crowded': as drawn, robots may overlap), QP = DAQP; wall "
        "(perf_counter) and this thread's CPU time (thread_time, less sensitive to the other "
        "jobs on the machine); the QP filter is the compiled tick "
        "(safety_filter.COMPILED), its QP solved per independent group of robots from 16 "
        "active robots (safety_filter.SPLIT); the grid is timed on the same inputs right after "
        "it:"
    )
    out(
        f"{'start':>8} {'N':>3} {'QP med':>8} {'QP p99':>8} {'cpu med':>8} {'cpu p99':>8} "
        f"{'QP-tick med':>11} {'QP-tick p99':>11} "
        f"{'QP ticks':>8} {'solves/QP-tick':>14} {'grid med':>9} {'grid p99':>9} "
        f"{'grid cpu med':>12} {'grid cpu p99':>12} {'min pair m':>10} {'infeasible':>10}"
    )
    for n, start in [(n, st) for st in starts for n in sizes]:
        sep = SafetyFilter().separation(KHEPERA4)
        prob0, lam = roomy(base, n, sep) if start == "roomy" else (base, 1.0)
        if start == "roomy" and lam == 1.0:
            continue  # the same rows as "spaced"
        if start == "crowded":
            init = random_feasible_state(base.geometry, base.gains, n, seed=n)
        else:
            init = spaced_start(prob0.geometry, prob0.gains, n, n, sep, KHEPERA4)
        prob = prob0.replace(graph=ring(n), initial=init, name=f"ring-{n}")
        rec = {"qp": [], "it": [], "grid": [], "inf": 0, "cpu": [], "gcpu": []}

        def timed(filt, ctrl, profile, *args, rec=rec):
            c0 = time.thread_time()
            t0 = time.perf_counter()
            r = filter_commands(filt, ctrl, profile, *args)
            t1 = time.perf_counter()
            c1 = time.thread_time()
            c1b = time.thread_time()
            t1b = time.perf_counter()
            grid_filter_commands(grid, ctrl, profile, *args)
            t2 = time.perf_counter()
            c2 = time.thread_time()
            rec["gcpu"].append(c2 - c1b)
            rec["qp"].append(t1 - t0)
            rec["cpu"].append(c1 - c0)
            rec["grid"].append(t2 - t1b)
            rec["it"].append(r.iterations)
            rec["inf"] += int(r.infeasible.any())
            return r

        loop_mod.filter_commands = timed
        try:
            rep = preflight(prob, KHEPERA4, 50.0, duration=ticks / 50.0,
                            safety_filter=SafetyFilter())  # fmt: skip
        finally:
            loop_mod.filter_commands = filter_commands
        a = rep.recorder.tick_arrays()
        z = a["x"] + 1j * a["y"]
        d = np.abs(z[:, :, None] - z[:, None, :])
        d[:, np.arange(n), np.arange(n)] = np.inf
        qp, it, gr = np.array(rec["qp"]), np.array(rec["it"]), np.array(rec["grid"])
        cpu, gcpu = np.array(rec["cpu"]), np.array(rec["gcpu"])
        act = it > 0
        out(
            f"{start:>8} {n:>3} {_q(qp, 50):>8.3f} {_q(qp, 99):>8.3f} {_q(cpu, 50):>8.3f} "
            f"{_q(cpu, 99):>8.3f} {_q(qp[act], 50):>11.3f} "
            f"{_q(qp[act], 99):>11.3f} {act.mean():>8.0%} "
            f"{(it[act].mean() if act.any() else 0):>14.2f} {_q(gr, 50):>9.3f} "
            f"{_q(gr, 99):>9.3f} {_q(gcpu, 50):>12.3f} {_q(gcpu, 99):>12.3f} "
            f"{d.min():>10.4f} {rec['inf']:>10}"
        )
        if n in (10, 50):
            lim = 1.0 if n == 10 else 5.0
            out(
                f"  target N = {n}: p99 <= {lim:g} ms: wall {_q(qp, 99):.3f} ms "
                f"({'met' if _q(qp, 99) <= lim else 'NOT met'}), thread CPU {_q(cpu, 99):.3f} ms "
                f"({'met' if _q(cpu, 99) <= lim else 'NOT met'}); p99 ratio to the grid "
                f"baseline (CPU) {_q(cpu, 99) / _q(gcpu, 99):.2f}"
            )


def convergence(cases, out) -> None:
    """Convergence time with and without the filter (pre-flight loop, 50 Hz, Khepera IV)."""
    from mobius_formation.analysis.convergence import orbit_period
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.config.scenario import load_scenario
    from mobius_formation.robot.preflight import preflight
    from mobius_formation.sim.safety_filter import SafetyFilter
    from mobius_formation.sim.sampled import convergence_criteria, convergence_time

    out(
        "\nconvergence, pre-flight loop at 50 Hz, Khepera IV (ttc: orbit error <= 5 % r_d and "
        "||q| - target| <= 0.01 from then on; NaN: not by the end or crossed):"
    )
    out(
        f"{'scenario':<18} {'T s':>5} {'filter':>6} {'crossed s':>9} {'ttc s':>7} "
        f"{'final |q|':>9} {'orbit err m':>11} {'min pair m':>10} {'min D':>8} "
        f"{'min body m':>10} {'interv.':>8} {'infeas.':>7} {'wall s':>7}"
    )
    for name, T in cases:
        p = load_scenario(name)
        target = 1.0 if p.gains.K < 0 else 0.0
        for filt in (None, SafetyFilter()):
            t0 = time.perf_counter()
            rep = preflight(p, KHEPERA4, 50.0, duration=T, safety_filter=filt)
            wall = time.perf_counter() - t0
            a = rep.recorder.tick_arrays()
            good, q, err = convergence_criteria(
                p.geometry,
                a["x"],
                a["y"],
                a["v_state"],
                a["yaw"],
                target,
                0.05,
                0.01,
                p.phase_offsets,
                p.gains.harmonics,
            )
            ttc = convergence_time(
                a["t"], good[:, None], orbit_period(p.geometry.sigma, p.gains.s_d)
            )[0]
            if rep.crossed_at is not None:
                ttc = float("nan")
            z = a["x"] + 1j * a["y"]
            d = np.abs(z[:, :, None] - z[:, None, :])
            d[:, np.arange(p.n), np.arange(p.n)] = np.inf
            s = rep.summary
            fs = s.get("safety_filter") or {}
            crossed = "-" if rep.crossed_at is None else f"{rep.crossed_at:.1f}"
            out(
                f"{name:<18} {T:>5.0f} {'on' if filt else 'off':>6} {crossed:>9} {ttc:>7.1f} "
                f"{q[-1]:>9.3f} {err[-1]:>11.3f} {d.min():>10.4f} {s['min_D_ratio']:>8.4f} "
                f"{s['min_fence_clearance_m'] - KHEPERA4.radius_m:>10.4f} "
                f"{fs.get('interventions', 0):>8} {fs.get('infeasible', 0):>7} {wall:>7.1f}"
            )


def main(argv: list[str]) -> None:
    unknown = [a for a in argv if a not in ("--quick", "--timing-only")]
    if unknown:
        raise SystemExit(
            f"python -m bench filter: unknown option {unknown[0]!r} (options: --quick, "
            "--timing-only)"
        )
    quick = "--quick" in argv
    only = "--timing-only" in argv
    rep = Report()
    out = rep.out
    out(
        header(
            f"filter{' --quick' if quick else ''}{' --timing-only' if only else ''}",
            f"machine: {machine()}",
        )
        + " (a shared machine: other jobs inflate the times)"
    )
    timing((4, 10, 20, 50), 100 if quick else 500, out)
    if only:  # the per-tick table alone (no convergence runs)
        out(f"load average at end: {load_average()}")
        rep.write(SECTION + ", per-tick timing only")
        return
    cases = [("paper-experiment", 30.0 if quick else 100.0)]
    cases.append(("gentle-balancing", 60.0 if quick else 600.0))
    # the spaced targets with the robots' gains (their Table I starts; converge in minutes)
    cases += [(name, 60.0 if quick else 400.0) for name in ("offset-sync-robots", "splay-robots")]
    convergence(cases, out)
    out(f"load average at end: {load_average()}")
    rep.write(SECTION)


if __name__ == "__main__":
    main(sys.argv[1:])
