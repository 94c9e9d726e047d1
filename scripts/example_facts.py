"""Runtime and outcome of every built-in scenario and every file in examples/ (README tables).

``.venv/bin/python scripts/example_facts.py [NAME_OR_PATH ...]``: for each scenario, one run
with the defaults of ``mobius-formation run`` (after a short warm-up run, so one-time
compilation is not counted), then: wall time, status, the convergence verdict
(:func:`mobius_formation.analysis.convergence.time_to_converge`: a time, or why not), final orbit
error [m] against r_d, final |q|, and the closest approach to the barrier.  Wall times depend
on the machine and its load; the load average is printed with them.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from mobius_formation import builtin_scenarios, load_scenario, simulate
from mobius_formation.config.scenario import simulation_settings

ROOT = Path(__file__).resolve().parents[1]


def main(names: list[str]) -> None:
    if not names:
        names = list(builtin_scenarios()) + sorted(
            str(p) for p in (ROOT / "examples").glob("*.toml")
        )
    for name in names:
        p = load_scenario(name)
        st = simulation_settings(name)
        kw = dict(
            rtol=st.rtol,
            atol=st.atol,
            resolution_floor=st.resolution_floor,
            orbit_tol=st.converge_orbit_tol,
            q_tol=st.converge_q_tol,
            progress=False,
        )
        simulate(p.replace(t_final=min(p.t_final, 1.0), samples=3), **kw)  # warm-up
        t0 = time.perf_counter()
        r = simulate(p, **kw)
        wall = time.perf_counter() - t0
        d = r.diagnostics
        conv = (
            f"converged by {d.time_to_converge:.1f} s"
            if d.time_to_converge is not None
            else d.convergence_note
        )
        print(
            f"{Path(name).stem}: N = {p.n}, T = {p.t_final:g} s, {wall:.2f} s wall "
            f"(load {os.getloadavg()[0]:.1f}), {r.status}, engine {r.engine['method']}; {conv}; "
            f"final orbit error {d.final_max_orbit_error_m:.3g} m (r_d = "
            f"{p.geometry.orbit_radius:g} m), final |q| = {d.final_order_parameter:.4g}; closest "
            f"approach 1 - |E|/delta_T = {d.min_barrier_gap:.2g}",
            flush=True,
        )


if __name__ == "__main__":
    main(sys.argv[1:])
