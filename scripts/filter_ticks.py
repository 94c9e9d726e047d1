"""One spaced start of a filter-campaign cell through the pre-flight's loop with the filter,
printed every 20 s: per robot ``D/delta_T^2``, ``|s~|/delta_S``, speed state, sent speed, the
nominal and sent turn rates, the closest pair and the body clearance to the fence; first the
orbit's own closest approach to the fence.

Usage: ``PYTHONPATH=. python scripts/filter_ticks.py TARGET N SEED SECONDS`` (e.g.
``offset-sync 4 1 300``).  The numbers behind bench/RESULTS.md's remark (session 13) that on
offset synchronization a Khepera body on the orbit is 0.011 m from the fence and meets the
body-clearance floor lap after lap.
"""

from __future__ import annotations

import sys

import numpy as np

from bench.filter import spaced_start
from bench.filter_campaign import _problem
from mobius_formation.analysis.feasibility import orbit_fence_clearance
from mobius_formation.config.robots import KHEPERA4
from mobius_formation.config.scenario import load_scenario
from mobius_formation.model.control import Controller
from mobius_formation.robot.preflight import preflight
from mobius_formation.sim.safety_filter import SafetyFilter


def main(argv: list[str]) -> None:
    name, n, seed, T = argv[0], int(argv[1]), int(argv[2]), float(argv[3])
    base = load_scenario(name)
    g = base.geometry
    c, _ = orbit_fence_clearance(g)
    print(
        f"orbit's closest approach to the fence {c:.4f} m; "
        f"a body on it {c - KHEPERA4.radius_m:.4f} m"
    )
    prob = _problem(name, n, spaced_start(g, base.gains, n, seed, 0.16, KHEPERA4))
    rep = preflight(prob, KHEPERA4, 50.0, duration=T, safety_filter=SafetyFilter())
    a = rep.recorder.tick_arrays()
    ctrl = Controller(prob.geometry, prob.gains, prob.graph, prob.phase_offsets)
    r = np.round
    for ti in range(0, len(a["t"]), 1000):
        z = a["x"][ti] + 1j * a["y"][ti]
        d = np.abs(z[:, None] - z[None])
        np.fill_diagonal(d, np.inf)
        m = ctrl.margins(a["x"][ti], a["y"][ti], a["v_state"][ti], a["yaw"][ti])
        print(
            f"t {a['t'][ti]:6.1f} D {r(a['D_ratio'][ti], 3)} s~ {r(m['speed_error_ratio'], 2)} "
            f"v_state {r(a['v_state'][ti], 3)} v_sent {r(a['v_cmd'][ti], 3)} "
            f"w_nominal {r(a['omega_raw'][ti], 2)} w_sent {r(a['omega_cmd'][ti], 2)} "
            f"closest pair {d.min():.3f} body clearance "
            f"{r(a['fence_clearance_m'][ti] - KHEPERA4.radius_m, 3)}"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
