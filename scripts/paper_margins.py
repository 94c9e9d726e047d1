"""Reproduce README's "What the paper's gains mean for a real robot" table and the
paper-balancing timing: ``.venv/bin/python scripts/paper_margins.py``.

For each built-in scenario: closest approach to the barrier (1 - |E|/delta_T, over every
accepted step), closest approach to the geofence [m], and how long some robot centre is within
1 mm / 1 cm of the geofence (at the output samples), final |q| and orbit error and the
convergence verdict (also for paper-sync run to 1500 s).  Then paper-balancing's wall time with the
default engine (compiled, compiled barrier chart) against the reference (scipy Radau, Python
barrier chart), measured in this process.
"""

from __future__ import annotations

import time

import numpy as np

from mobius_formation import load_scenario, simulate


def _verdict(d) -> str:
    if d.time_to_converge is not None:
        return f"converged by {d.time_to_converge:.1f} s"
    return d.convergence_note


def main() -> None:
    for name in ("paper-balancing", "paper-sync", "gentle-balancing"):
        p = load_scenario(name)
        r = simulate(p, progress=False)
        d = r.diagnostics
        clr = p.geometry.fence_clearance(r.x + 1j * r.y)
        dt = r.t[1] - r.t[0]
        within = {thr: float((clr < thr).any(axis=1).sum() * dt) for thr in (1e-3, 1e-2)}
        print(
            f"{name:17s} gap {d.min_barrier_gap:.2g} (agent {d.min_D_agent}, "
            f"t = {d.min_D_time:.1f} s); fence {d.min_fence_clearance_m:.2g} m (agent "
            f"{d.min_fence_clearance_agent}, t = {d.min_fence_clearance_time:.1f} s); within "
            f"1 mm {within[1e-3]:.0f} s, within 1 cm {within[1e-2]:.0f} s; |q| "
            f"{d.final_order_parameter:.2g}, orbit error {d.final_max_orbit_error_m:.2g} m, "
            + _verdict(d)
        )
    long = simulate(load_scenario("paper-sync").replace(t_final=1500.0, samples=15001))
    d = long.diagnostics
    print(
        f"paper-sync to 1500 s: |q| {d.final_order_parameter:.7f}, orbit error "
        f"{d.final_max_orbit_error_m:.2g} m, " + _verdict(d)
    )
    p = load_scenario("paper-balancing")
    simulate(p.replace(t_final=10.0, samples=11), progress=False)  # warm-up (JIT cache)
    t0 = time.perf_counter()
    a = simulate(p, progress=False)
    wa = time.perf_counter() - t0
    t0 = time.perf_counter()
    b = simulate(p, method="radau", progress=False)
    wb = time.perf_counter() - t0
    print(
        f"paper-balancing wall time: default ({a.engine['method']}) {wa:.2f} s; reference "
        f"({b.engine['method']}) {wb:.2f} s -> {wb / wa:.0f}x; final states agree to "
        f"{np.max(np.abs(a.x[-1] - b.x[-1])):.1e} m"
    )


if __name__ == "__main__":
    main()
