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

``python scripts/bench_ring.py --multirate-cost [--sizes 1000] [--t-final 20] [--rtol 1e-8]
[--cap S] [--repeat R]``: ``multirate``'s cost per accepted agent step against its yardstick
in the same process (issue 22): one agent's isolated Radau step of the same size, i.e. the
same per-agent kernel integrating every agent once over the *same* windows (the multirate
run's ``info["window_sizes"]``) with its neighbour input fixed at the prediction
(``integrate_multirate(..., one_sweep_windows=...)``: one Jacobi sweep per window, no
re-integration).  Prints, per size, both runs' process CPU time, accepted agent steps, RHS
evaluations and LU decompositions per step, and the ratio of the CPU times per step, with the
sweeps per window and the integrations per accepted agent step of the multirate run.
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


def _cost_line(name: str, r, cpu: float, wall: float) -> str:
    e = r.info
    steps = max(r.n_steps, 1)
    return (
        f"    {name:10s} {r.status:18s} t = {r.t_last:6.2f}, wall {wall:7.2f} s, cpu {cpu:7.2f} s,"
        f" accepted agent steps {r.n_steps}, all sweeps {e['agent_steps_all_sweeps']},"
        f" windows {e['n_windows']}, sweeps {e['n_sweeps']}, retries {e['n_window_retries']}"
        f" (interp. {e['n_interpolation_rejects']}), nfev/step {r.nfev / steps:.2f},"
        f" nlu/step {r.nlu / steps:.2f}, cpu/step {cpu / steps * 1e6:.3f} us"
    )


def multirate_cost(argv: list[str]) -> None:
    """The ``--multirate-cost`` mode (see the module docstring)."""
    import numpy as np

    from bench.cases import CASES, _ring
    from mobius_formation.model.planes import to_transformed
    from mobius_formation.sim.engines.multirate import integrate_multirate, warm_up

    sizes = [int(s) for s in _opt(argv, "--sizes", "1000").split(",")]
    t_final = float(_opt(argv, "--t-final", "20"))
    rtol = float(_opt(argv, "--rtol", "1e-8"))
    cap = float(_opt(argv, "--cap", "600"))
    repeat = int(_opt(argv, "--repeat", "1"))
    warm_up()
    print(
        f"multirate cost: rtol {rtol:g}, atol {rtol * 1e-3:g}, t_final {t_final:g} s, "
        f"cap {cap:.0f} s, cpus {os.cpu_count()}, load {os.getloadavg()[0]:.2f}",
        flush=True,
    )
    for n in sizes:
        p = CASES[f"ring-{n}"]() if f"ring-{n}" in CASES else _ring(n)()
        r0, v0, th0 = p.initial_normalised()
        if p.plane == "transformed":
            rho, s, g = to_transformed(p.geometry, r0, v0, th0)
            y0 = np.column_stack([rho.real, rho.imag, s, g]).ravel()
        else:
            y0 = np.column_stack([r0.real, r0.imag, v0, th0]).ravel()
        ts = np.linspace(0.0, t_final, 11)
        kw = {"rtol": rtol, "atol": rtol * 1e-3, "max_wall_time": cap}
        cpu_mr, cpu_iso, ratios = [], [], []
        for rep in range(repeat):
            c0, w0 = time.process_time(), time.perf_counter()
            mr = integrate_multirate(p.law, p.plane, y0, ts, **kw)
            c_mr, w_mr = time.process_time() - c0, time.perf_counter() - w0
            c0, w0 = time.process_time(), time.perf_counter()
            iso = integrate_multirate(
                p.law, p.plane, y0, ts, one_sweep_windows=mr.info["window_sizes"], **kw
            )
            c_iso, w_iso = time.process_time() - c0, time.perf_counter() - w0
            cpu_mr.append(c_mr)
            cpu_iso.append(c_iso)
            ratios.append((c_mr / max(mr.n_steps, 1)) / (c_iso / max(iso.n_steps, 1)))
            print(f"  N = {n} ({p.plane} plane), rep {rep + 1}, load {os.getloadavg()[0]:.2f}")
            print(_cost_line("multirate", mr, c_mr, w_mr))
            print(_cost_line("isolated", iso, c_iso, w_iso), flush=True)
        e = mr.info
        per_mr = min(cpu_mr) / max(mr.n_steps, 1)
        per_iso = min(cpu_iso) / max(iso.n_steps, 1)
        bs = np.asarray(e.get("agent_steps_by_sweep", [0]), dtype=float) / max(mr.n_steps, 1)
        print(
            f"  N = {n}: cpu per accepted agent step (least of {repeat}): multirate "
            f"{per_mr * 1e6:.3f} us, isolated {per_iso * 1e6:.3f} us, ratio {per_mr / per_iso:.3f}"
            f" (per repetition: {', '.join(f'{x:.3f}' for x in ratios)}); sweeps per window "
            f"{e['n_sweeps'] / max(e['n_windows'], 1):.2f}, integrations per accepted step "
            f"{e['agent_steps_all_sweeps'] / max(mr.n_steps, 1):.3f} (by sweep "
            f"{np.round(bs[bs > 0], 3).tolist()}), load {os.getloadavg()[0]:.2f}",
            flush=True,
        )


def main(argv: list[str]) -> None:
    if "-h" in argv or "--help" in argv:
        print(__doc__)
        return
    if "--multirate-cost" in argv:
        multirate_cost(argv)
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
