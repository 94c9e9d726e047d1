"""Benchmark: ``python -m bench [--quick]`` prints each figure and writes bench/RESULTS.md;
``python -m bench cold`` measures the cold start (:mod:`bench.cold`);
``python -m bench filter [--quick] [--timing-only]`` times the QP safety filter against the grid
search it replaced and its cost in convergence (:mod:`bench.filter`), and writes its section;
``python -m bench faults mc|sweep SCENARIO`` runs the Monte-Carlo pre-flight under a lab's
faults (:mod:`bench.faults`);
``python -m bench filter-campaign [--starts K ...]`` runs issue 23's done-when measurement of the
filter (:mod:`bench.filter_campaign`) and writes its section;
``python -m bench panel [--quick]`` runs the engine panel (:mod:`bench.panel`: every engine and
``auto`` on seven cases, idle and with a busy neighbour process) and writes its section;
``python -m bench link-loss [--quick]`` measures convergence under random link loss
(:mod:`bench.link_loss`: 8 robots, a ring plus chords, balancing) and writes its section;
``python -m bench qp-solvers [--quick]`` replays the filter's own QPs through DAQP, OSQP and
Clarabel (:mod:`bench.qp_solvers`) and writes its section (not with ``--quick``);
``python -m bench sampled-filter [--quick]`` times the filtered sampled batch with its batched
pass-check against the per-start filter path (:mod:`bench.sampled_filter`) and writes its
section.

Figures (baseline = scipy Radau + analytic Jacobian + numpy RHS, ``method="radau"``, measured
in the same run), for the compiled engines ``radau-numba`` and ``chart-numba``: paper sync
T=300 at equal final-state error vs a tight Radau reference; ring scaling (``auto`` and every
compiled engine: time per simulated second per agent and per step per agent, wall time capped
per size, and how the cost per step grows with N; the ring-of-10,000 target is for ``auto``);
batch throughput; controller latency (N=100); CLI wall time.
"""

from __future__ import annotations

import math
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench._common import Report, machine, utc_date
from bench._common import load_average as _load


def _final(r):
    return np.column_stack([r.x[-1], r.y[-1], r.v[-1], r.theta[-1]])


def main(quick: bool = False) -> None:
    from mobius_formation import load_scenario, simulate
    from mobius_formation.model.control import Controller
    from mobius_formation.model.graphs import ring
    from mobius_formation.model.problem import Problem, random_feasible_state
    from mobius_formation.sim.batch import simulate_batch
    from mobius_formation.sim.realtime import RealtimeController

    rep = Report()
    out = rep.out
    bench0 = time.perf_counter()
    out(f"machine: {machine()}, {platform.platform()}")
    out(
        f"date: {utc_date()}; command: python -m bench{' --quick' if quick else ''}; load "
        f"average at start: {_load()}"
    )
    p = load_scenario("paper-sync").replace(samples=301)
    # 1. paper sync at equal error
    ref = simulate(p, method="radau", rtol=1e-12, atol=1e-15, progress=False)
    R = _final(ref)
    out("\n## paper sync, T = 300 (final-state error vs Radau rtol 1e-12)")
    rows = {}
    engines = ("radau", "radau-numba", "chart-numba")
    for meth in ("radau-numba", "chart-numba"):  # compile / load the cache outside timing
        simulate(p.replace(t_final=1.0, samples=2), method=meth, progress=False)
    for meth, rtols in (
        ("radau", [1e-8, 1e-9, 1e-10]),
        ("radau-numba", [1e-8, 1e-9, 1e-10, 1e-11]),
        ("chart-numba", [1e-8, 1e-9, 1e-10, 1e-11]),
    ):
        for rt in rtols:
            t0 = time.perf_counter()
            r = simulate(p, method=meth, rtol=rt, atol=rt * 1e-3, progress=False)
            w = time.perf_counter() - t0
            e = float(np.abs(_final(r) - R).max())
            rows[(meth, rt)] = (w, e)
            out(
                f"  {meth:10s} rtol {rt:.0e}: {w:7.3f} s, final error {e:.2e}, "
                f"{r.diagnostics.n_steps} steps, status {r.status}"
            )
    for target in (1e-6, 1e-7, 1e-8):
        best = {
            m: min((w for (mm, _), (w, e) in rows.items() if mm == m and e <= target), default=None)
            for m in engines
        }
        base = best["radau"]
        parts = []
        for m in engines[1:]:
            if best[m] is None:
                parts.append(f"{m} not reached")
            elif base is None:
                parts.append(f"{m} {best[m]:.3f} s (baseline did not reach it)")
            else:
                parts.append(f"{m} {best[m]:.3f} s -> {base / best[m]:.1f}x")
        bs = f"{base:.3f} s" if base else "not reached"
        out(f"  error <= {target:.0e}: radau {bs}; " + "; ".join(parts) + " (target 20x)")
    w1 = rows[("radau", 1e-9)][0]
    w2 = rows[("radau-numba", 1e-9)][0]
    out(
        f"  same rtol 1e-9 (same algorithm): radau {w1:.3f} s, radau-numba {w2:.3f} s -> "
        f"{w1 / w2:.1f}x (target 20x)"
    )
    # 2. scaling
    out(
        "\n## ring scaling, T = 100 (rtol 1e-8), wall time per simulated second per agent "
        "and per step per agent"
    )
    geom, gains = p.geometry, p.gains
    sizes = [5, 50, 500] if quick else [5, 50, 500, 1000, 3000, 10000]
    # auto: what a user gets (engines.handover.plan_run); chart-numba: one shared step with
    # its charts open throughout; radau-numba: shared steps, then the charted engine of
    # chart_engine_after; multirate: per-agent steps throughout
    scale_engines = ("radau", "auto", "radau-numba", "chart-numba", "multirate")
    labels = {
        "radau-numba": "radau-numba (then charts)",
        "chart-numba": "chart-numba (shared step)",
    }

    def cap_for(n: int) -> float:
        return (15.0 if quick else 25.0) if n <= 1000 else 150.0

    # load every kernel the runs below use outside their timing: multirate, and the
    # block (Schur) Newton that the shared-step engines take above 4N = DENSE_MAX
    simulate(p.replace(t_final=1.0, samples=2), method="multirate", progress=False)
    init12 = random_feasible_state(geom, gains, 12, seed=12)
    warm12 = Problem(geom, ring(12), gains, init12, t_final=1.0, samples=2)
    for meth in ("radau-numba", "chart-numba"):
        simulate(warm12, method=meth, progress=False)
    out(
        "  (each run capped at 25 s of wall time up to N = 1000, 150 s above (--quick: 15 s); "
        "baseline only up to N = 500; 'radau-numba (then charts)' hands over, when a margin "
        "falls below 1e-8, to chart-numba up to AUTO_SHARED_STEP_MAX_AGENTS agents and to "
        "multirate above; cost per step: shared-step engines per step per agent, multirate per "
        "agent step of every sweep)"
    )
    big = None
    per_step: dict[str, dict[int, float]] = {m: {} for m in scale_engines}
    for n in sizes:
        # small initial errors (5 % of the feasible set), so that the run measures the
        # engines; with the barrier-chart hand-over (as simulate() does by default)
        init = random_feasible_state(
            geom, gains, n, seed=n, error_fraction=0.05, speed_fraction=0.05
        )
        pr = Problem(geom, ring(n), gains, init, t_final=100.0, samples=11)
        per_m = {}
        for meth in scale_engines:
            if meth == "radau" and n > 500:
                continue
            t0 = time.perf_counter()
            r = simulate(
                pr,
                method=meth,
                rtol=1e-8,
                atol=1e-11,
                progress=False,
                max_wall_time=cap_for(n),
                barrier_chart=True,
                check=False,
            )
            w = time.perf_counter() - t0
            tr = float(r.t[-1]) if r.t.size else 0.0
            if r.stop_time is not None:
                tr = float(r.stop_time)
            per = w / max(tr, 1e-9) / n
            per_m[meth] = per
            e = r.engine
            mr = e.get("n_windows") is not None
            if mr and r.diagnostics.handoff is None:
                ns_step = w / max(e["agent_steps_all_sweeps"], 1) * 1e9
                cost = f"{ns_step:.0f} ns per agent step (all sweeps)"
            elif r.diagnostics.handoff is None:
                ns_step = w / max(r.diagnostics.n_steps, 1) / n * 1e9
                cost = f"{ns_step:.0f} ns per step per agent"
            else:
                ns_step = math.nan
                h = r.diagnostics.handoff
                w2 = h.get("second_leg_wall_s", math.nan)
                cost = (
                    f"shared steps to t = {h['t']:.1f} s ({w - w2:.2f} s), then "
                    f"{h['continued_with']} ({w2:.2f} s)"
                )
            per_step[meth][n] = ns_step
            out(
                f"  N = {n:6d} {labels.get(meth, meth):28s}: {w:7.2f} s for t = {tr:6.1f} s "
                f"({r.status}), {r.diagnostics.n_steps} steps, "
                f"{r.diagnostics.rhs_evaluations} RHS, {per * 1e6:.2f} us per sim-second per "
                f"agent, min D ratio {r.diagnostics.min_D_ratio:.1e}, {cost}"
            )
            if mr:
                out(
                    f"             {e['n_windows']} windows, {e['n_sweeps']} sweeps, agent "
                    f"steps median {e['agent_steps_median']:.0f}, max {e['agent_steps_max']}, "
                    f"all sweeps {e['agent_steps_all_sweeps']}"
                )
            if meth == "auto" and n == sizes[-1]:
                big = (n, w, tr, r.status, e.get("method", ""))
        if "radau" in per_m:
            out(
                "             ratio vs baseline: "
                + ", ".join(f"{m} {per_m['radau'] / per_m[m]:.1f}x" for m in scale_engines[1:])
            )
    out("  cost per step per agent relative to the smallest N measured (linear in N: 1.0):")
    for meth, row in per_step.items():
        row = {k: v for k, v in row.items() if k >= 50 and math.isfinite(v)}
        if len(row) > 1:
            n0 = min(row)
            out(
                f"    {meth:12s} "
                + ", ".join(f"N = {k}: {v / row[n0]:.2f}" for k, v in row.items())
                + f" (N = {n0}: {row[n0]:.0f} ns)"
            )
    if big is not None and big[0] < 10000:
        out(f"  (the 20 s target is for N = 10000, T = 100; this run stopped at N = {big[0]})")
    elif big is not None:
        n, w, tr, stt, label = big
        done = stt == "success" and tr >= 100.0
        verdict = (
            f"met ({20.0 / w:.1f}x under)"
            if done and w <= 20.0
            else f"MISSED (reached t = {tr:.1f} s, {stt}, in {w:.1f} s)"
        )
        out(f"  N = {n}, T = 100 with auto ({label}): {w:.1f} s (target 20 s): {verdict}")
    # 3. batch
    out("\n## batch throughput, N = 5, T = 300, rtol 1e-8 (engine: auto)")
    B = 40 if quick else 100
    probs = [
        p.replace(initial=random_feasible_state(geom, gains, 5, seed=i), samples=31)
        for i in range(B)
    ]
    nb0 = 4 if quick else 8
    t0 = time.perf_counter()
    for q in probs[:nb0]:
        simulate(q, method="radau", rtol=1e-8, atol=1e-11, progress=False, barrier_chart=False)
    wb = time.perf_counter() - t0
    base_rate = nb0 / wb * 60
    out(f"  baseline (scipy radau, serial, first {nb0} scenarios): {base_rate:.0f} per minute")
    for meth in ("auto",):
        simulate_batch(probs[:2], rtol=1e-8, method=meth)
        t0 = time.perf_counter()
        res = simulate_batch(probs, rtol=1e-8, method=meth)
        w = time.perf_counter() - t0
        st = res.status
        out(
            f"  {meth:11s}: {B} scenarios in {w:.2f} s -> {B / w * 60:.0f} per minute "
            f"({B / w * 60 / base_rate:.1f}x baseline; target 1000/min); success "
            f"{st.count('success')}, barrier_resolution_lost "
            f"{st.count('barrier_resolution_lost')}, V non-increasing in "
            f"{int(res.column('lyapunov_nonincreasing').sum())}"
        )
    # 4. controller latency
    out("\n## controller call, N = 100")
    g = ring(100)
    s0 = random_feasible_state(geom, gains, 100, seed=1)
    rtc = RealtimeController(geom, gains, g)
    u, om = np.empty(100), np.empty(100)
    K = 20000
    t0 = time.perf_counter()
    for _ in range(K):
        rtc.compute(s0.x, s0.y, s0.v, s0.theta, u, om)
    lat = (time.perf_counter() - t0) / K
    ctrl = Controller(geom, gains, g)
    t0 = time.perf_counter()
    for _ in range(2000):
        ctrl(s0.x, s0.y, s0.v, s0.theta)
    lat0 = (time.perf_counter() - t0) / 2000
    out(
        f"  compiled {lat * 1e6:.2f} us (target 20 us); numpy Controller {lat0 * 1e6:.1f} us "
        f"-> {lat0 / lat:.1f}x"
    )
    # 5. CLI
    out("\n## `mobius-formation run paper-sync` from a cold shell (cache warm)")
    exe = Path(sys.executable).with_name("mobius-formation")
    cli = {}
    tmp = Path(tempfile.mkdtemp(prefix="bench_cli_"))
    for i, label in enumerate(("radau", "default engine (auto: chart-numba at N = 5)")):
        # a fresh results folder each run (the CLI refuses to write into a non-empty one)
        cmd = [str(exe), "run", "paper-sync", "--out", str(tmp / f"run{i}"), "--no-progress"]
        if label == "radau":
            cmd += ["--method", "radau"]
        t0 = time.perf_counter()
        cp = subprocess.run(cmd, capture_output=True, check=False, text=True)
        cli[label] = time.perf_counter() - t0
        ratio = f" ({cli['radau'] / cli[label]:.1f}x baseline)" if label != "radau" else ""
        failed = "" if cp.returncode == 0 else f" -- FAILED: {cp.stderr.strip()[-200:]}"
        out(
            f"  {label}: {cli[label]:.2f} s wall{ratio}, exit {cp.returncode} (target 1.5 s)"
            f"{failed}"
        )
    shutil.rmtree(tmp, ignore_errors=True)
    out(
        f"\ntotal benchmark wall time: {time.perf_counter() - bench0:.0f} s; load average at "
        f"the end: {_load()}"
    )
    path = Path(__file__).with_name("RESULTS.md")
    text = rep.section("# Benchmark results (`python -m bench`)")
    old = path.read_text() if path.exists() else ""
    from bench.panel import SECTION

    if SECTION in old:  # keep the panel's section (python -m bench panel)
        text += "\n" + SECTION + old.split(SECTION, 1)[1]
    path.write_text(text)


if __name__ == "__main__":
    if sys.argv[1:2] == ["cold"]:
        from bench.cold import main as cold_main

        cold_main(sys.argv[2:])
    elif sys.argv[1:2] == ["filter"]:
        from bench.filter import main as filter_main

        filter_main(sys.argv[2:])
    elif sys.argv[1:2] == ["tune"]:
        from bench.tune import main as tune_main

        tune_main(sys.argv[2:])
    elif sys.argv[1:2] == ["filter-campaign"]:
        from bench.filter_campaign import main as campaign_main

        campaign_main(sys.argv[2:])
    elif sys.argv[1:2] == ["panel"]:
        from bench.panel import main as panel_main

        panel_main(sys.argv[2:])
    elif sys.argv[1:2] == ["link-loss"]:
        from bench.link_loss import main as link_loss_main

        link_loss_main(sys.argv[2:])
    elif sys.argv[1:2] == ["qp-solvers"]:
        from bench.qp_solvers import main as qp_solvers_main

        qp_solvers_main(sys.argv[2:])
    elif sys.argv[1:2] == ["sampled-filter"]:
        from bench.sampled_filter import main as sampled_filter_main

        sampled_filter_main(sys.argv[2:])
    elif sys.argv[1:2] == ["faults"]:
        from bench.faults import main as faults_main

        faults_main(sys.argv[2:])
    else:
        main(quick="--quick" in sys.argv)
