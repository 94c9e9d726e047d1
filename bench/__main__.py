"""Benchmark: ``python -m bench [--quick]`` prints each figure and writes bench/RESULTS.md.

Figures (baseline = scipy Radau + analytic Jacobian + numpy RHS, measured in the same run):
paper sync T=300 at equal final-state error vs a tight Radau reference; ring scaling (time per
simulated second per agent); batch throughput; controller latency (N=100); CLI wall time.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def _final(r):
    return np.column_stack([r.x[-1], r.y[-1], r.v[-1], r.theta[-1]])


def main(quick: bool = False) -> None:
    from mobius_formation import load_scenario, simulate
    from mobius_formation.batch import simulate_batch
    from mobius_formation.control import Controller
    from mobius_formation.graphs import ring
    from mobius_formation.problem import Problem, random_feasible_state
    from mobius_formation.realtime import RealtimeController

    lines: list[str] = []

    def out(s: str) -> None:
        print(s, flush=True)
        lines.append(s)

    out(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}, {platform.platform()}")
    p = load_scenario("paper-sync").replace(samples=301)
    # 1. paper sync at equal error
    ref = simulate(p, method="radau", rtol=1e-12, atol=1e-15, progress=False)
    R = _final(ref)
    out("\n## paper sync, T = 300 (final-state error vs Radau rtol 1e-12)")
    rows = {}
    for meth, rtols in (("radau", [1e-8, 1e-9, 1e-10]),
                        ("rosenbrock", [1e-10, 1e-11, 1e-12, 1e-13])):
        for rt in rtols:
            t0 = time.perf_counter()
            r = simulate(p, method=meth, rtol=rt, atol=rt * 1e-3, progress=False)
            w = time.perf_counter() - t0
            e = float(np.abs(_final(r) - R).max())
            rows[(meth, rt)] = (w, e)
            out(f"  {meth:10s} rtol {rt:.0e}: {w:7.3f} s, final error {e:.2e}, "
                f"{r.diagnostics.n_steps} steps, status {r.status}")
    for target in (1e-6, 1e-7):
        best = {m: min((w for (mm, _), (w, e) in rows.items() if mm == m and e <= target),
                       default=None) for m in ("radau", "rosenbrock")}
        if best["radau"] and best["rosenbrock"]:
            out(f"  error <= {target:.0e}: radau {best['radau']:.3f} s, rosenbrock "
                f"{best['rosenbrock']:.3f} s -> speed-up {best['radau'] / best['rosenbrock']:.1f}x"
                " (target 20x)")
        else:
            out(f"  error <= {target:.0e}: not reached by {[k for k, v in best.items() if not v]}")
    # 2. scaling
    out("\n## ring scaling, T = 100 (rtol 1e-8), wall time per simulated second per agent")
    geom, gains = p.geometry, p.gains
    sizes = [5, 50, 500] if quick else [5, 50, 500, 5000, 10000]
    for n in sizes:
        pr = Problem(geom, ring(n), gains, random_feasible_state(geom, gains, n, seed=n),
                     t_final=100.0, samples=11)
        t0 = time.perf_counter()
        r = simulate(pr, method="rosenbrock", rtol=1e-8, atol=1e-11, progress=False,
                     max_wall_time=120.0)
        w = time.perf_counter() - t0
        tr = float(r.t[-1])
        per = w / max(tr, 1e-9) / n
        out(f"  N = {n:6d}: {w:8.2f} s for t = {tr:.1f} s ({r.status}), {r.diagnostics.n_steps}"
            f" steps, {per * 1e6:.2f} us per sim-second per agent, "
            f"{w / max(r.diagnostics.n_steps, 1) / n * 1e9:.0f} ns per step per agent")
    # 3. batch
    out("\n## batch throughput, N = 5, T = 300, rtol 1e-8")
    B = 40 if quick else 200
    probs = [p.replace(initial=random_feasible_state(geom, gains, 5, seed=i), samples=31)
             for i in range(B)]
    simulate_batch(probs[:2], rtol=1e-8)
    t0 = time.perf_counter()
    res = simulate_batch(probs, rtol=1e-8)
    w = time.perf_counter() - t0
    st = res.status
    out(f"  {B} scenarios in {w:.2f} s -> {B / w * 60:.0f} per minute (target 1000); "
        f"success {st.count('success')}, barrier_resolution_lost "
        f"{st.count('barrier_resolution_lost')}, V non-increasing in "
        f"{int(res.column('lyapunov_nonincreasing').sum())}")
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
    out(f"  compiled {lat * 1e6:.2f} us (target 20 us); numpy Controller {lat0 * 1e6:.1f} us "
        f"-> {lat0 / lat:.1f}x")
    # 5. CLI
    out("\n## `mobius-formation run paper-sync` from a cold shell (cache warm)")
    exe = Path(sys.executable).with_name("mobius-formation")
    for label in ("default engine", "rosenbrock"):
        cmd = [str(exe), "run", "paper-sync", "--out", "/tmp/_bench_cli", "--no-progress"]
        if label == "rosenbrock":
            cmd += ["--method", "rosenbrock", "--rtol", "1e-11", "--atol", "1e-14"]
        t0 = time.perf_counter()
        subprocess.run(cmd, capture_output=True, check=False)
        out(f"  {label}: {time.perf_counter() - t0:.2f} s wall (target 3 s)")
    Path(__file__).with_name("RESULTS.md").write_text(
        "# Benchmark results (`python -m bench`)\n\n```\n" + "\n".join(lines) + "\n```\n")


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
