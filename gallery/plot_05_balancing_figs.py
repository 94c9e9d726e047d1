"""
# Figs. 2 and 4: Möbius phase-shift-coupled balancing

The paper's balancing run (K = +0.04, Table I states, ring graph). One agent's barrier margin
shrinks like e^{−0.6 t} after ~60 s and reaches ~1e-17 at t ≈ 97 s: the simulator hands the
run to the barrier chart (docs: *The barrier chart*) and runs it to 1200 s.

`tests/test_simulate.py::test_barrier_resolution_lost_is_reported_honestly` checks the margin's
decay (NOTES.md: 1.8e-5 at 60 s, 7.4e-8 at 70 s); the chart's values are verified in
`tests/test_chart.py` (a 50-digit mpmath window). The README's table (`scripts/paper_margins.py`)
quotes the closest approach printed here: 1 − |E|/δ_T = 3.6e-17 at t = 97 s, 8e-14 m to the
geofence.
"""

import matplotlib.pyplot as plt
import numpy as np

from mobius_formation import load_scenario, simulate
from mobius_formation.plotting import fig_original_plane, fig_transformed_plane

res = simulate(load_scenario("paper-balancing"), progress=False)
d = res.diagnostics
print(res.status, "-", res.message.splitlines()[0])
print(
    f"closest approach 1 - |E|/delta_T = {d.min_barrier_gap:.2g} "
    f"(agent {d.min_D_agent}, t = {d.min_D_time:.0f} s)"
)
print(f"closest to the geofence: {d.min_fence_clearance_m:.2g} m")
print(f"|q(1200 s)| = {abs(res.q[-1]):.2e}  (balanced: 0)")
print(f"converged (orbit error <= 5 cm, ||q|| <= 0.01) by t = {d.time_to_converge} s")
i60 = np.searchsorted(res.t, 60.0)
print(
    "min_k D_k/delta_T^2 at t = 60 s:",
    f"{1 - (res.E_abs[i60] / res.problem.geometry.delta_T).max() ** 2:.2g}",
)
_ = plt.figure(fig_original_plane(res))
# %%
_ = plt.figure(fig_transformed_plane(res))
