"""``python -m bench filter-campaign``: the safety filter's "done when" measurement (issue 23).

For every spaced target (a scenario name: its geometry, gains and pattern; offset
synchronization gets even offsets ``2 pi k / N``), every ``N`` and every command latency, from
``--starts`` random feasible starts with the robots apart (:func:`bench.filter.spaced_start`),
the sampled loop (:func:`~mobius_formation.robot.preflight.preflight`: ``ControlLoop`` + the
simulated plant, 10 substeps per tick, the plant's command latency = the filter's
``latency_s``) runs at 50 Hz with Khepera IV limits and the QP filter
(:func:`~mobius_formation.sim.safety_filter.filter_commands`, the shipped function, called by
the loop), and the unfiltered continuous-time ``simulate`` runs on the same start.  Per run:

* the smallest pair distance and body-to-fence clearance over all ticks and substeps the
  pre-flight records, the smallest ``D / delta_T^2`` and the largest ``|s~| / delta_S``;
* ticks where the QP needed a slack (infeasible), and the longest run of consecutive ones;
* the sampled convergence time (orbit error <= 5 % ``r_d``, ``||q| - target| <= 0.01`` from
  then on, :func:`~mobius_formation.sim.sampled.convergence_time`) against the continuous-time
  unfiltered one (``simulate``'s ``time_to_converge``): converged within 1.25x?
* whether the filter intervened during the last orbit period of the run.

Each run lasts ``1.25 x`` the continuous-time convergence time plus two orbit periods (capped by
``--cap``).  The section is written into bench/RESULTS.md.

Usage: ``python -m bench filter-campaign [--starts K] [--n 4,5,8] [--targets offset-sync,
paper-balancing] [--latency 0,0.02] [--cap SECONDS] [--barrier-floor F]``.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

SECTION = "## Safety filter campaign: issue 23's done-when (`python -m bench filter-campaign`)"


def _arg(argv, name, default):
    if name in argv:
        return argv[argv.index(name) + 1]
    return default


def one_run(base, n: int, seed: int, latency: float, cap: float, **filter_kw) -> dict:
    """One start: continuous-time unfiltered reference, then the filtered sampled loop
    (``SafetyFilter(latency_s=latency, **filter_kw)``)."""
    import mobius_formation.robot.loop as loop_mod
    from bench.filter import spaced_start
    from mobius_formation import simulate
    from mobius_formation.analysis.convergence import orbit_period
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.model.graphs import ring
    from mobius_formation.robot.fleet import FleetOptions
    from mobius_formation.robot.preflight import preflight
    from mobius_formation.sim.safety_filter import SafetyFilter, filter_commands
    from mobius_formation.sim.sampled import convergence_criteria, convergence_time

    filt = SafetyFilter(latency_s=latency, **filter_kw)
    init = spaced_start(base.geometry, base.gains, n, seed, filt.separation(KHEPERA4), KHEPERA4)
    offsets = None
    if base.phase_offsets is not None:
        offsets = 2 * np.pi * np.arange(n) / n
    prob = base.replace(graph=ring(n), initial=init, phase_offsets=offsets, name=f"{base.name}-{n}")
    period = orbit_period(prob.geometry.sigma, prob.gains.s_d)
    cont = simulate(prob.replace(t_final=cap, samples=int(cap) + 1), progress=False)
    ttc_c = cont.diagnostics.time_to_converge
    T = cap if ttc_c is None else min(cap, 1.25 * ttc_c + 2 * period)
    rec = {"inf": [], "chg": []}

    def wrapped(*args, rec=rec):
        r = filter_commands(*args)
        rec["inf"].append(bool(r.infeasible.any()))
        rec["chg"].append(bool(r.changed.any() or r.infeasible.any()))
        return r

    loop_mod.filter_commands = wrapped
    try:
        rep = preflight(
            prob, KHEPERA4, 50.0, duration=T, safety_filter=filt,
            fleet_options=FleetOptions(cmd_latency_s=latency),
        )  # fmt: skip
    finally:
        loop_mod.filter_commands = filter_commands
    a = rep.recorder.tick_arrays()
    target = 1.0 if prob.gains.K < 0 else 0.0
    good, q, err = convergence_criteria(
        prob.geometry, a["x"], a["y"], a["v_state"], a["yaw"], target, 0.05, 0.01,
        phase_offsets=offsets,
    )  # fmt: skip
    ttc = float(convergence_time(a["t"], good[:, None], period)[0])
    if rep.crossed_at is not None:
        ttc = float("nan")
    z = a["x"] + 1j * a["y"]
    d = np.abs(z[:, :, None] - z[:, None, :])
    d[:, np.arange(n), np.arange(n)] = np.inf
    inf = np.array(rec["inf"], bool)
    chg = np.array(rec["chg"], bool)
    run = 0
    longest = 0
    for b in inf:
        run = run + 1 if b else 0
        longest = max(longest, run)
    last = int(round(period * 50.0))
    s = rep.summary
    return {
        "T": T,
        "ttc_cont": float("nan") if ttc_c is None else float(ttc_c),
        "ttc": ttc,
        "min_pair_tick": float(d.min()),
        "min_pair": float(s.get("min_pair_distance_m", d.min())),
        "min_body": float(s["min_fence_clearance_m"] - KHEPERA4.radius_m),
        "min_D": float(s["min_D_ratio"]),
        "max_S": float(s["max_speed_error_ratio"]),
        "ticks": int(inf.size),
        "inf_ticks": int(inf.sum()),
        "inf_run": longest,
        "interv_last_period": int(chg[-last:].sum()) if chg.size else 0,
        "crossed": rep.crossed_at is not None,
    }


def main(argv: list[str]) -> None:
    from bench.filter import _commit
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.config.scenario import load_scenario

    starts = int(_arg(argv, "--starts", "100"))
    sizes = [int(x) for x in _arg(argv, "--n", "4,5,8").split(",")]
    targets = _arg(argv, "--targets", "offset-sync,paper-balancing").split(",")
    lats = [float(x) for x in _arg(argv, "--latency", "0,0.02").split(",")]
    cap = float(_arg(argv, "--cap", "900"))
    kw = {}
    if "--barrier-floor" in argv:  # SafetyFilter.min_barrier_margin
        kw["min_barrier_margin"] = float(_arg(argv, "--barrier-floor", "0.002"))
    sep = 2 * KHEPERA4.radius_m + 0.02
    lines: list[str] = []

    def out(s: str) -> None:
        print(s, flush=True)
        lines.append(s)

    out(
        f"date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; commit {_commit()}; "
        f"command: python -m bench filter-campaign {' '.join(argv)}; load average at start: "
        + ", ".join(f"{x:.2f}" for x in os.getloadavg())
    )
    out(
        f"starts per cell {starts} (seeds 0..{starts - 1}), 50 Hz, Khepera IV, pair floor "
        f"{sep:.2f} m, run length min(cap {cap:.0f} s, 1.25 x continuous ttc + 2 orbit periods)"
    )
    out(
        f"{'target':<16} {'N':>2} {'lat s':>5} {'runs':>4} {'min pair m':>10} {'min body m':>10} "
        f"{'min D':>7} {'max |s~|/dS':>11} {'inf ticks':>9} {'inf max run':>11} "
        f"{'conv <=1.25x':>12} {'ttc/ttc_c med':>13} {'quiet last T':>12} {'wall s':>7}"
    )
    for name in targets:
        base = load_scenario(name)
        for n in sizes:
            for lat in lats:
                t0 = time.perf_counter()
                rs = [one_run(base, n, seed, lat, cap, **kw) for seed in range(starts)]
                wall = time.perf_counter() - t0
                ratio = np.array([r["ttc"] / r["ttc_cont"] for r in rs])
                conv = np.nan_to_num(ratio, nan=np.inf) <= 1.25
                med = float(np.nanmedian(ratio)) if np.isfinite(ratio).any() else np.nan
                ticks = sum(r["ticks"] for r in rs)
                inf = sum(r["inf_ticks"] for r in rs)
                quiet = sum(r["interv_last_period"] == 0 for r in rs)
                out(
                    f"{name:<16} {n:>2} {lat:>5.2f} {len(rs):>4} "
                    f"{min(r['min_pair'] for r in rs):>10.4f} "
                    f"{min(r['min_body'] for r in rs):>10.4f} {min(r['min_D'] for r in rs):>7.4f} "
                    f"{max(r['max_S'] for r in rs):>11.3f} "
                    f"{inf:>4} ({inf / max(ticks, 1):.2%}) {max(r['inf_run'] for r in rs):>11} "
                    f"{conv.mean():>12.0%} {med:>13.2f} "
                    f"{quiet:>5}/{len(rs):<6} {wall:>7.0f}"
                )
                for seed, r in enumerate(rs):
                    if not (conv[seed] and r["interv_last_period"] == 0 and r["inf_run"] < 2):
                        out(
                            f"    seed {seed}: ttc {r['ttc']:.1f} s vs continuous "
                            f"{r['ttc_cont']:.1f} s, run {r['T']:.0f} s, min pair "
                            f"{r['min_pair']:.4f} m, infeasible ticks {r['inf_ticks']} (max run "
                            f"{r['inf_run']}), interventions in the last period "
                            f"{r['interv_last_period']}, crossed {r['crossed']}"
                        )
    out("load average at end: " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    from bench.panel import _write_section

    _write_section(SECTION + "\n\n```\n" + "\n".join(lines) + "\n```\n", SECTION)


if __name__ == "__main__":
    main(sys.argv[1:])
