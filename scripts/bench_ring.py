"""Ring scaling of the compiled engines (issue 10 target: ring of 10,000, T = 100, <= 20 s).

``python scripts/bench_ring.py [--sizes 1000,3000,10000] [--engines auto,chart-numba,...]
[--rtol R] [--cap S] [--profile]``: one line per (size, engine) with status, wall time, the
process's CPU time (all threads; on a loaded machine a steadier measure of the work than
the wall time), t reached, steps, RHS evaluations, windows/sweeps (multirate), the
hand-over, the time per step per agent, and the machine's load average
(``os.getloadavg``) when the run ended -- on a shared machine compare engines of the same
run only.  ``--profile`` prints the cProfile top entries (cumulative) of each run: the
Python side of the drivers, with every compiled kernel call counted as one entry (its share
is the kernel's share).
"""

from __future__ import annotations

import cProfile
import io
import os
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _opt(argv, flag, default):
    return argv[argv.index(flag) + 1] if flag in argv else default


def describe(r, wall: float, cpu: float = float("nan")) -> str:
    """One line: status, wall, CPU time of the process (all threads), t reached, steps, nfev,
    multirate windows/sweeps, hand-over."""
    d, e = r.diagnostics, r.engine
    tr = r.stop_time if r.stop_time is not None else float(r.t[-1])
    parts = [
        f"{wall:7.2f} s",
        f"cpu {cpu:7.2f} s",
        f"{r.status:20s}",
        f"t = {tr:6.1f}",
        f"steps {d.n_steps}",
        f"nfev {d.rhs_evaluations}",
        f"nlu {d.lu_decompositions}",
    ]
    first = e.get("first_engine") or {}
    if d.handoff is not None:
        h = d.handoff
        w2 = h.get("second_leg_wall_s", float("nan"))
        parts.append(
            f"hand-over at t = {h['t']:.2f} to {h['continued_with']} "
            f"(legs {wall - w2:.2f} s + {w2:.2f} s)"
        )
        if "n_windows" not in first and "n_steps" in first:
            parts.append(f"first-leg steps {first['n_steps']}")
    if "n_windows" in e:
        parts.append(
            f"windows {e['n_windows']} sweeps {e['n_sweeps']} retries {e['n_window_retries']} "
            f"agent steps (all sweeps) {e['agent_steps_all_sweeps']}"
        )
    n = r.problem.n
    if "n_windows" not in e and d.handoff is None and d.n_steps:
        parts.append(f"{wall / d.n_steps / n * 1e9:.0f} ns/step/agent")
    parts.append(f"load {os.getloadavg()[0]:.2f}")
    return ", ".join(parts)


def main(argv: list[str]) -> None:
    if "-h" in argv or "--help" in argv:
        print(__doc__)
        return
    from bench.cases import CASES
    from mobius_formation import simulate

    sizes = [int(s) for s in _opt(argv, "--sizes", "1000,3000,10000").split(",")]
    engines = _opt(argv, "--engines", "auto,chart-numba,radau-numba,multirate").split(",")
    rtol = float(_opt(argv, "--rtol", "nan"))
    cap = float(_opt(argv, "--cap", "150"))
    prof = "--profile" in argv
    kw = {} if rtol != rtol else {"rtol": rtol, "atol": rtol * 1e-3}
    from bench.panel import _warm_up

    _warm_up([e for e in engines if e != "auto"])
    print(f"rtol {kw.get('rtol', 'default')}, cap {cap:.0f} s, cpus {os.cpu_count()}", flush=True)
    from bench.cases import _ring

    for n in sizes:
        p = CASES[f"ring-{n}"]() if f"ring-{n}" in CASES else _ring(n)()
        for e in engines:
            pr = cProfile.Profile() if prof else None
            c0 = time.process_time()
            t0 = time.perf_counter()
            if pr:
                pr.enable()
            r = simulate(p, method=e, progress=False, max_wall_time=cap, check=False, **kw)
            if pr:
                pr.disable()
            w = time.perf_counter() - t0
            c = time.process_time() - c0
            print(f"  N = {n:6d} {e:12s} {describe(r, w, c)}", flush=True)
            if pr:
                s = io.StringIO()
                pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(18)
                print(s.getvalue(), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
